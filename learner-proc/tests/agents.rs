//! Behaviour of the CrossQ and SAC agents as the training loop sees them: the policy-delay schedule, the
//! actor's equivalence with `shared::policy`, complete state for checkpoints, refusal of bad batches, and
//! a small learning problem both must solve.

use learner_proc::agent::{Agent, AgentError, StateVisitor};
use learner_proc::batch::Batch;
use learner_proc::sac::{CrossQ, CrossQParams, Sac, SacParams};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::ScheduleAt;
use shared::policy::Policy;

const OBS: usize = 14;
const ACT: usize = 2;

fn small_crossq(batch: usize, seed: u64) -> CrossQ {
    CrossQ::new(CrossQParams {
        batch_size: batch,
        actor_hidden: vec![16, 16],
        critic_hidden: vec![32, 32],
        seed,
        ..CrossQParams::default()
    })
}

fn small_sac(batch: usize, seed: u64) -> Sac {
    Sac::new(SacParams {
        batch_size: batch,
        actor_hidden: vec![16, 16],
        critic_hidden: vec![32, 32],
        seed,
        ..SacParams::default()
    })
}

/// A batch of standard normal observations, rewards and squashed actions, every fifth row terminal.
fn random_batch(size: usize, rng: &mut ChaCha8Rng) -> Batch {
    let mut v = |n: usize| {
        let mut x = vec![0.0; n];
        shared::policy::fill_standard_normal(rng, &mut x);
        x
    };
    let obs = v(size * OBS);
    let actions: Vec<f32> = v(size * ACT).iter().map(|a| a.tanh()).collect();
    let rewards = v(size);
    let next_obs = v(size * OBS);
    let terminated = (0..size).map(|i| (i % 5 == 0) as u8 as f32).collect();
    Batch {
        size,
        obs,
        actions,
        rewards,
        next_obs,
        terminated,
    }
}

#[test]
fn actor_and_temperature_update_on_every_third_update_as_sbx() {
    let mut agent = small_crossq(8, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut updated = Vec::new();
    let mut alphas = Vec::new();
    let mut first_entropy = None;
    for _ in 0..9 {
        let b = random_batch(8, &mut rng);
        let s = agent.update(&b.view()).unwrap();
        updated.push(s.actor_updated);
        alphas.push(agent.temperature.alpha());
        if s.actor_updated && first_entropy.is_none() {
            first_entropy = Some(s.entropy);
            // First Adam step on log_alpha * (H - H_target): log_alpha moves by lr against the sign of the gap.
            let gap = s.entropy - agent.params.target_entropy;
            let want = -agent.params.alpha_adam.lr * gap.signum();
            let got = agent.temperature.log_alpha.value[0];
            assert!(
                (got - want).abs() < 1e-6,
                "log_alpha {got}, expected {want}"
            );
            assert_eq!(
                s.alpha_loss, 0.0,
                "the loss uses log_alpha before the step, 0"
            );
        }
    }
    assert!(first_entropy.is_some());
    let expected: Vec<bool> = (1..=9).map(|n| n % 3 == 0).collect();
    assert_eq!(updated, expected);
    // The temperature moves only on those updates.
    assert_eq!(alphas[0], 1.0);
    assert_eq!(alphas[1], 1.0);
    assert_ne!(alphas[2], 1.0);
    assert_eq!(alphas[3], alphas[2]);
    assert_eq!(agent.n_updates(), 9);
}

/// The lockstep learner grants the next env step before updates that `actor_changes_within` calls harmless:
/// what the actor process would receive must then be the same bits before and after them.
#[test]
fn updates_said_to_leave_the_actor_leave_its_published_parameters() {
    let agents: [(&str, Box<dyn Agent>); 2] = [
        ("crossq", Box::new(small_crossq(8, 3))),
        ("sac", Box::new(small_sac(8, 3))),
    ];
    for (name, mut agent) in agents {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let len = agent.policy_layout().len;
        let (mut before, mut after) = (vec![0.0f32; len], vec![0.0f32; len]);
        let mut changed = Vec::new();
        for _ in 0..7 {
            let predicted = agent.actor_changes_within(1);
            assert!(
                agent.actor_changes_within(3),
                "{name}: three updates always include an actor step"
            );
            agent.write_actor_params(&mut before);
            agent
                .update(&random_batch(8, &mut rng).view())
                .unwrap();
            agent.write_actor_params(&mut after);
            let differs = before
                .iter()
                .zip(&after)
                .any(|(a, b)| a.to_bits() != b.to_bits());
            assert_eq!(
                differs,
                predicted,
                "{name}, update {}: actor changed {differs}, predicted {predicted}",
                agent.n_updates()
            );
            changed.push(differs);
        }
        let expected: Vec<bool> = match name {
            // CrossQ's policy delay 3; SAC's (SBX default) 1.
            "crossq" => (1..=7).map(|n| n % 3 == 0).collect(),
            _ => vec![true; 7],
        };
        assert_eq!(changed, expected, "{name}");
    }
}

#[test]
fn learner_actor_and_shared_policy_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for agent in [
        &mut small_crossq(8, 3) as &mut dyn Agent,
        &mut small_sac(8, 3),
    ] {
        for _ in 0..6 {
            let b = random_batch(8, &mut rng);
            agent.update(&b.view()).unwrap();
        }
        let layout = agent.policy_layout().clone();
        let mut params = vec![0.0; layout.len];
        agent.write_actor_params(&mut params);
        layout.check_params(&params).unwrap();
        let mut policy = Policy::new(layout, 4);
        for trial in 0..4 {
            let mut obs = vec![0.0; OBS];
            shared::policy::fill_standard_normal(&mut rng, &mut obs);
            let (mut learner_a, mut shared_a) = ([0.0; ACT], [0.0; ACT]);
            agent.act(&obs, &mut learner_a, true, &mut rng).unwrap();
            policy.act(&params, &obs, 1, None, &mut shared_a).unwrap();
            for j in 0..ACT {
                assert!(
                    (learner_a[j] - shared_a[j]).abs() < 1e-5,
                    "trial {trial}: {learner_a:?} vs {shared_a:?}"
                );
            }
            // Stochastic actions from the same RNG state agree too.
            let mut r1 = ChaCha8Rng::seed_from_u64(trial);
            let mut r2 = r1.clone();
            agent.act(&obs, &mut learner_a, false, &mut r1).unwrap();
            let mut noise = [0.0; ACT];
            shared::policy::fill_standard_normal(&mut r2, &mut noise);
            policy
                .act(&params, &obs, 1, Some(&noise), &mut shared_a)
                .unwrap();
            for j in 0..ACT {
                assert!(
                    (learner_a[j] - shared_a[j]).abs() < 1e-5,
                    "stochastic {learner_a:?} vs {shared_a:?}"
                );
            }
        }
    }
}

/// Saves every tensor and counter by name.
#[derive(Default)]
struct Saved {
    tensors: Vec<(String, Vec<f32>)>,
    counters: Vec<(String, u64)>,
}

impl StateVisitor for Saved {
    fn tensor(&mut self, name: &str, data: &mut [f32]) {
        self.tensors.push((name.to_string(), data.to_vec()));
    }
    fn counter(&mut self, name: &str, value: &mut u64) {
        self.counters.push((name.to_string(), *value));
    }
}

struct Load<'a>(&'a Saved);

impl StateVisitor for Load<'_> {
    fn tensor(&mut self, name: &str, data: &mut [f32]) {
        let (_, v) = self
            .0
            .tensors
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("missing {name}"));
        data.copy_from_slice(v);
    }
    fn counter(&mut self, name: &str, value: &mut u64) {
        *value = self
            .0
            .counters
            .iter()
            .find(|(n, _)| n == name)
            .unwrap_or_else(|| panic!("missing {name}"))
            .1;
    }
}

/// The learnable tensors of `agent` (no Adam moments, no normalisation statistics).
fn learnable(agent: &mut dyn Agent) -> Vec<(String, Vec<f32>)> {
    let mut saved = Saved::default();
    agent.visit_state(&mut saved);
    saved
        .tensors
        .into_iter()
        .filter(|(n, _)| !(n.contains("adam") || n.ends_with(".mean") || n.ends_with(".var")))
        .collect()
}

/// Per learnable value of the actor or the critics: (name, how far `update` moved it).
fn moves(agent: &mut dyn Agent, update: impl FnOnce(&mut dyn Agent)) -> Vec<(String, f32)> {
    let before = learnable(agent);
    update(agent);
    let after = learnable(agent);
    before
        .iter()
        .zip(&after)
        .filter(|((name, _), _)| name.starts_with("actor") || name.starts_with("critic"))
        .flat_map(|((name, b), (_, a))| b.iter().zip(a).map(|(b, a)| (name.clone(), a - b)))
        .collect()
}

#[test]
fn a_scaled_learning_rate_scales_the_step_of_actor_and_critics() {
    // Adam's first step moves each value by lr * g / (|g| + eps), +-lr whatever the gradient's size: half the
    // rate moves every value half as far. The actor's first step comes with the third update, after critic
    // steps that differ, so only the actor's step sizes compare there.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let batches: Vec<Batch> = (0..3).map(|_| random_batch(8, &mut rng)).collect();
    let agents: [fn() -> Box<dyn Agent>; 2] = [
        || Box::new(small_crossq(8, 1)),
        || Box::new(small_sac(8, 1)),
    ];
    for make in agents {
        let step = |scale: f32, updates: usize| {
            let mut agent = make();
            agent.set_schedule(ScheduleAt { lr_scale: f64::from(scale), target_entropy: -2.0 });
            let mut rate = 0.0;
            let moved = moves(agent.as_mut(), |agent| {
                for b in &batches[..updates] {
                    rate = agent.update(&b.view()).unwrap().learning_rate;
                }
            });
            (rate, moved)
        };
        let ((rate_full, full), (rate_half, half)) = (step(1.0, 1), step(0.5, 1));
        assert!(rate_full > 0.0 && rate_half == 0.5 * rate_full, "{rate_half} {rate_full}");
        let critic_moved = full.iter().filter(|(_, d)| *d != 0.0).count();
        assert!(critic_moved > 100, "{critic_moved}");
        for ((name, f), (_, h)) in full.iter().zip(&half) {
            assert!((h - 0.5 * f).abs() <= 1e-3 * f.abs() + 1e-9, "{name}: {h} against {f}");
        }
        let ((_, full), (_, half)) = (step(1.0, 3), step(0.5, 3));
        let actor: Vec<(f32, f32)> = full
            .iter()
            .zip(&half)
            .filter(|((name, f), _)| name.starts_with("actor") && *f != 0.0)
            .map(|((_, f), (_, h))| (f.abs(), h.abs()))
            .collect();
        assert!(actor.len() > 100, "{}", actor.len());
        let halved = actor
            .iter()
            .filter(|(f, h)| (h - 0.5 * f).abs() <= 1e-2 * f)
            .count();
        assert!(halved * 100 >= actor.len() * 90, "{halved} of {} actor steps halved", actor.len());
    }
}

#[test]
fn the_target_entropy_set_steers_the_temperature() {
    // The temperature's loss is log_alpha * (entropy - target): a target far below the entropy lowers alpha at
    // its first step (the third update), one far above raises it.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let batches: Vec<Batch> = (0..4).map(|_| random_batch(8, &mut rng)).collect();
    let alpha_after = |target: f32| {
        let mut agent = small_crossq(8, 1);
        agent.set_schedule(ScheduleAt { lr_scale: 1.0, target_entropy: f64::from(target) });
        let stats: Vec<_> = batches.iter().map(|b| agent.update(&b.view()).unwrap()).collect();
        (stats[0].alpha, stats[3].alpha)
    };
    let (start, low) = alpha_after(-50.0);
    let (_, high) = alpha_after(50.0);
    assert!(low < start && start < high, "alpha {start} -> {low} (target -50) and {high} (target 50)");
}

#[test]
fn restored_state_continues_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let batches: Vec<Batch> = (0..8).map(|_| random_batch(8, &mut rng)).collect();
    let mut a = small_crossq(8, 1);
    for b in &batches[..4] {
        a.update(&b.view()).unwrap();
    }
    let mut saved = Saved::default();
    a.visit_state(&mut saved);
    let names: Vec<&str> = saved.tensors.iter().map(|(n, _)| n.as_str()).collect();
    for needed in [
        "actor.bn0.mean",
        "actor.head.weight.adam_v",
        "critic1.fc2.weight",
        "critic0.bn2.var",
        "log_alpha",
    ] {
        assert!(names.contains(&needed), "{needed} missing from {names:?}");
    }
    let counters: Vec<&str> = saved.counters.iter().map(|(n, _)| n.as_str()).collect();
    for needed in [
        "critic0.bn1.steps",
        "adam.critic.t",
        "adam.alpha.t",
        "n_updates",
        "rng.word_pos_lo",
    ] {
        assert!(
            counters.contains(&needed),
            "{needed} missing from {counters:?}"
        );
    }
    let mut b = small_crossq(8, 77);
    b.visit_state(&mut Load(&saved));
    for batch in &batches[4..] {
        let (sa, sb) = (
            a.update(&batch.view()).unwrap(),
            b.update(&batch.view()).unwrap(),
        );
        // Actor figures of steps without an actor update repeat the last one, which is not state.
        if sa.actor_updated {
            assert_eq!(sa, sb);
        } else {
            assert_eq!(
                (sa.critic_loss, sa.mean_q, sa.alpha, sa.n_updates),
                (sb.critic_loss, sb.mean_q, sb.alpha, sb.n_updates)
            );
        }
    }
    let (mut pa, mut pb) = (
        vec![0.0; a.policy_layout().len],
        vec![0.0; b.policy_layout().len],
    );
    a.write_actor_params(&mut pa);
    b.write_actor_params(&mut pb);
    assert_eq!(pa, pb);
}

#[test]
fn bad_batches_are_refused_by_field() {
    let mut agent = small_crossq(8, 1);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut b = random_batch(8, &mut rng);
    b.rewards[3] = f32::NAN;
    match agent.update(&b.view()) {
        Err(AgentError::NonFinite {
            field: "rewards",
            index: 3,
            ..
        }) => {}
        other => panic!("expected a NonFinite rewards error, got {other:?}"),
    }
    b.rewards[3] = 0.0;
    b.obs.pop();
    assert!(matches!(
        agent.update(&b.view()),
        Err(AgentError::BatchShape { field: "obs", .. })
    ));
    let small = random_batch(4, &mut rng);
    assert!(matches!(
        agent.update(&small.view()),
        Err(AgentError::BatchSize {
            got: 4,
            expected: 8
        })
    ));
    assert_eq!(agent.n_updates(), 0);
    // The one check of the hyper-parameters is the config's, under its names.
    let mut config = shared::config::Config::default();
    config.learner.crossq.policy_delay = 0;
    let err = learner_proc::any_agent::AnyAgent::from_config(&config)
        .err()
        .unwrap();
    assert!(err.to_string().contains("policy_delay"), "{err}");
}

/// A one-step problem: reward -(a0 - 0.5)^2 - (a1 + 0.3)^2 whatever the (random) observation, every
/// transition terminal, so Q(s, a) = r and the best deterministic action is (0.5, -0.3) everywhere.
/// Observations vary, as they do in the task: with a constant one, train-mode normalisation sees zero variance.
fn learn_bandit(agent: &mut dyn Agent, updates: usize, batch: usize) -> [f32; ACT] {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for _ in 0..updates {
        let mut b = random_batch(batch, &mut rng);
        for r in 0..batch {
            let a = &mut b.actions[r * ACT..(r + 1) * ACT];
            for v in a.iter_mut() {
                *v = v.clamp(-0.99, 0.99);
            }
            b.rewards[r] = -(a[0] - 0.5).powi(2) - (a[1] + 0.3).powi(2);
            b.terminated[r] = 1.0;
        }
        agent.update(&b.view()).unwrap();
    }
    let mut mean = [0.0; ACT];
    let trials = 20;
    for _ in 0..trials {
        let mut obs = vec![0.0f32; OBS];
        shared::policy::fill_standard_normal(&mut rng, &mut obs);
        let mut out = [0.0; ACT];
        agent.act(&obs, &mut out, true, &mut rng).unwrap();
        for j in 0..ACT {
            mean[j] += out[j] / trials as f32;
        }
    }
    mean
}

#[test]
fn both_agents_solve_a_one_step_bandit() {
    // A small temperature: the entropy bonus would otherwise pull the squashed mean towards 0.
    let mut crossq = CrossQ::new(CrossQParams {
        alpha_init: 0.05,
        ..small_crossq(64, 2).params
    });
    let a = learn_bandit(&mut crossq, 3000, 64);
    eprintln!("CrossQ action {a:?}");
    assert!(
        (a[0] - 0.5).abs() < 0.15 && (a[1] + 0.3).abs() < 0.15,
        "CrossQ action {a:?}"
    );
    let mut sac = Sac::new(SacParams {
        alpha_init: 0.05,
        ..small_sac(64, 2).params
    });
    let a = learn_bandit(&mut sac, 3000, 64);
    assert!(
        (a[0] - 0.5).abs() < 0.15 && (a[1] + 0.3).abs() < 0.15,
        "SAC action {a:?}"
    );
}

#[test]
fn critics_per_core_and_threaded_products_give_the_same_updates() {
    // Width 512 puts the hidden products above the threading threshold in the threaded configuration.
    let make = |parallel_critics: bool| {
        CrossQ::new(CrossQParams {
            batch_size: 8,
            actor_hidden: vec![16, 16],
            critic_hidden: vec![512, 512],
            seed: 5,
            parallel_critics,
            ..CrossQParams::default()
        })
    };
    let (mut a, mut b) = (make(true), make(false));
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    for _ in 0..4 {
        let batch = random_batch(8, &mut rng);
        let (sa, sb) = (
            a.update(&batch.view()).unwrap(),
            b.update(&batch.view()).unwrap(),
        );
        assert!(
            (sa.critic_loss - sb.critic_loss).abs() <= 1e-5 * sa.critic_loss.abs().max(1.0),
            "{sa:?} {sb:?}"
        );
    }
    let (mut pa, mut pb) = (
        vec![0.0; a.policy_layout().len],
        vec![0.0; b.policy_layout().len],
    );
    a.write_actor_params(&mut pa);
    b.write_actor_params(&mut pb);
    let worst = pa
        .iter()
        .zip(&pb)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-5, "actor parameters differ by {worst}");
}
