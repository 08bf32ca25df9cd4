//! Finite-difference checks of the hand-written backward passes on whole networks: a batch-normalised
//! critic ensemble over the joint `[s; s']` batch (through the batch statistics and the concatenation), and
//! the actor's loss through the critics in eval mode.
#![allow(clippy::needless_range_loop)]

use learner_proc::agent::StateVisitor;
use learner_proc::nn::Mode;
use learner_proc::nn::actor::{Actor, ActorConfig};
use learner_proc::nn::batch_renorm::BatchRenormConfig;
use learner_proc::nn::critic::{CriticConfig, Critics};
use learner_proc::nn::matmul::MatMulConfig;
use learner_proc::sac::{ActorStepBuffers, actor_loss_grad};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const OBS: usize = 3;
const ACT: usize = 2;
const B: usize = 5;

/// Copies every tensor and counter out, or back in.
#[derive(Default)]
struct Snapshot {
    tensors: Vec<Vec<f32>>,
    counters: Vec<u64>,
    restoring: bool,
    i: usize,
    j: usize,
}

impl StateVisitor for Snapshot {
    fn tensor(&mut self, _: &str, data: &mut [f32]) {
        if self.restoring {
            data.copy_from_slice(&self.tensors[self.i]);
            self.i += 1;
        } else {
            self.tensors.push(data.to_vec());
        }
    }
    fn counter(&mut self, _: &str, value: &mut u64) {
        if self.restoring {
            *value = self.counters[self.j];
            self.j += 1;
        } else {
            self.counters.push(*value);
        }
    }
}

impl Snapshot {
    fn restore(&mut self, f: impl FnOnce(&mut Self)) {
        self.restoring = true;
        self.i = 0;
        self.j = 0;
        f(self);
    }
}

fn data(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = vec![0.0; n];
    shared::policy::fill_standard_normal(&mut rng, &mut v);
    v
}

fn brn() -> BatchRenormConfig {
    BatchRenormConfig {
        warmup_steps: 1_000_000,
        ..BatchRenormConfig::default()
    }
}

fn critics(seed: u64, rows: usize) -> Critics {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Critics::new(
        CriticConfig {
            obs_dim: OBS,
            action_dim: ACT,
            hidden: vec![7, 6],
            n_critics: 2,
            batch_norm: Some(brn()),
            max_rows: rows,
            parallel: true,
        },
        MatMulConfig::default(),
        &mut rng,
    )
}

/// Loss of the critic step's shape: only the first half of the joint batch carries weight.
fn joint_loss(c: &mut Critics, parts: &[(&[f32], &[f32])], w: &[f32]) -> f64 {
    c.forward(parts, Mode::Train);
    (0..2)
        .map(|k| {
            c.q(k)
                .iter()
                .zip(w)
                .map(|(&q, &w)| f64::from(q) * f64::from(w))
                .sum::<f64>()
        })
        .sum()
}

fn check(name: &str, analytic: f32, fd: f64) {
    let tol = 2e-3 * (1.0 + fd.abs());
    assert!(
        (f64::from(analytic) - fd).abs() < tol,
        "{name}: analytic {analytic} vs finite difference {fd}"
    );
}

#[test]
fn critic_gradient_through_the_joint_batch_statistics() {
    let (obs, act, next_obs, next_act) = (
        data(B * OBS, 1),
        data(B * ACT, 2),
        data(B * OBS, 3),
        data(B * ACT, 4),
    );
    let mut w: Vec<f32> = data(2 * B, 5);
    w[B..].fill(0.0); // the s' half gets no direct gradient, as in CrossQ
    let mut c = critics(7, 2 * B);
    // Put the BatchRenorm affine parameters and the biases away from their trivial initial values.
    for net in &mut c.nets {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        net.for_each_param(&mut |p| {
            if p.value.len() < 10 {
                shared::policy::fill_standard_normal(&mut rng, &mut p.value);
                p.value.iter_mut().for_each(|v| *v = 1.0 + 0.3 * *v);
            }
        });
    }
    let parts: [(&[f32], &[f32]); 2] = [(&obs, &act), (&next_obs, &next_act)];
    let mut snap = Snapshot::default();
    c.visit("c", &mut snap);

    joint_loss(&mut c, &parts, &w);
    for k in 0..2 {
        c.nets[k].backward(&w, true, true);
    }
    let analytic: Vec<Vec<Vec<f32>>> = c
        .nets
        .iter_mut()
        .map(|n| {
            let mut g = Vec::new();
            n.for_each_param(&mut |p| g.push(p.grad.clone()));
            g
        })
        .collect();
    let input_grad: Vec<f32> = (0..2 * B)
        .flat_map(|r| c.action_grad(0, r).to_vec())
        .collect();

    let h = 2e-3f32;
    let mut checked = 0;
    for k in 0..2 {
        let n_params = analytic[k].len();
        for pi in 0..n_params {
            let len = analytic[k][pi].len();
            for e in (0..len).step_by(len.div_ceil(6)) {
                let eval = |c: &mut Critics, snap: &mut Snapshot, delta: f32| {
                    snap.restore(|s| c.visit("c", s));
                    let mut idx = 0;
                    c.nets[k].for_each_param(&mut |p| {
                        if idx == pi {
                            p.value[e] += delta;
                        }
                        idx += 1;
                    });
                    joint_loss(c, &parts, &w)
                };
                let fd = (eval(&mut c, &mut snap, h) - eval(&mut c, &mut snap, -h))
                    / (2.0 * f64::from(h));
                check(
                    &format!("critic {k} param {pi} [{e}]"),
                    analytic[k][pi][e],
                    fd,
                );
                checked += 1;
            }
        }
    }
    // Gradient with respect to the actions (through the concatenation and the input normalisation), critic 0.
    for r in [0, 3, B + 1] {
        for j in 0..ACT {
            let eval = |c: &mut Critics, snap: &mut Snapshot, delta: f32| {
                snap.restore(|s| c.visit("c", s));
                let (mut a, mut na) = (act.clone(), next_act.clone());
                if r < B {
                    a[r * ACT + j] += delta
                } else {
                    na[(r - B) * ACT + j] += delta
                }
                c.forward(&[(&obs, &a), (&next_obs, &na)], Mode::Train);
                c.q(0)
                    .iter()
                    .zip(&w)
                    .map(|(&q, &w)| f64::from(q) * f64::from(w))
                    .sum::<f64>()
            };
            let fd =
                (eval(&mut c, &mut snap, h) - eval(&mut c, &mut snap, -h)) / (2.0 * f64::from(h));
            check(
                &format!("dQ0/da row {r} dim {j}"),
                input_grad[r * ACT + j],
                fd,
            );
        }
    }
    assert!(checked > 30);
}

#[test]
fn actor_gradient_through_eval_mode_critics() {
    let obs = data(B * OBS, 21);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut actor = Actor::new(
        ActorConfig {
            obs_dim: OBS,
            action_dim: ACT,
            hidden: vec![6, 5],
            batch_norm: Some(brn()),
            log_std_min: -20.0,
            log_std_max: 2.0,
            max_rows: B,
        },
        MatMulConfig::default(),
        &mut rng,
    );
    let mut c = critics(8, B);
    // Give the critics' running statistics non-trivial values, as after training.
    for _ in 0..5 {
        let (o, a) = (data(B * OBS, 30), data(B * ACT, 31));
        c.forward(&[(&o, &a)], Mode::Train);
    }
    let alpha = 0.7;
    let noise_seed = ChaCha8Rng::seed_from_u64(99);
    let mut buf = ActorStepBuffers::new(B, ACT, 2);
    let mut snap = Snapshot::default();
    actor.visit("a.", &mut snap);
    actor_loss_grad(
        &mut actor,
        &mut c,
        &obs,
        B,
        alpha,
        &mut noise_seed.clone(),
        &mut buf,
    )
    .unwrap();
    let mut analytic = Vec::new();
    actor
        .net
        .for_each_param(&mut |p| analytic.push(p.grad.clone()));

    let h = 2e-3f32;
    for pi in 0..analytic.len() {
        let len = analytic[pi].len();
        for e in (0..len).step_by(len.div_ceil(5)) {
            let mut eval = |delta: f32| {
                snap.restore(|s| actor.visit("a.", s));
                let mut idx = 0;
                actor.net.for_each_param(&mut |p| {
                    if idx == pi {
                        p.value[e] += delta;
                    }
                    idx += 1;
                });
                let (loss, _) = actor_loss_grad(
                    &mut actor,
                    &mut c,
                    &obs,
                    B,
                    alpha,
                    &mut noise_seed.clone(),
                    &mut buf,
                )
                .unwrap();
                f64::from(loss)
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * f64::from(h));
            check(&format!("actor param {pi} [{e}]"), analytic[pi][e], fd);
        }
    }
}
