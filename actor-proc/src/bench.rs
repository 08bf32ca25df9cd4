//! The round-trip benchmark: this process plays the simulator (and, once, the learner) against a spawned
//! `actor-proc serve`, sends one observation batch at a time and sleeps on the action event until the answer,
//! so each figure is notify -> wake -> inference -> notify -> wake through iceoryx2, as in lockstep training.
//!
//! `actor-proc bench-roundtrip` prints p50 / p99 / p99.9 / max in microseconds, for the forward pass alone and
//! for the whole round trip, once per `--busy-processes` entry: with that many processes spinning beside it, so
//! the idle machine and a busy one are measured in the same run. Idle cores of a virtual machine wake slowly,
//! and on busy cores the default scheduler puts milliseconds into the tail; `--realtime-priority` runs both
//! sides as `pipeline.realtime_priority` does (see `protocol::process`).

use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use protocol::{
    ActionInlet, ActionRecord, BatchHeader, ObservationOutlet, ObservationRecord, ProtocolConfig,
    Role, RunName, RunNode, StepPorts, Stream, WeightsHeader, WeightsOutlet,
};
use shared::policy::PolicyLayout;

use crate::brain::Brain;
use crate::cli::BenchArgs;

/// How long the spawned actor may take to attach, and one answer may take at most.
const ATTACH_TIMEOUT: Duration = Duration::from_secs(20);
const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);
/// Batches the actor may answer before it acts with the published weights.
const WEIGHTS_PICKUP_BATCHES: u64 = 1_000;

pub fn run(args: BenchArgs) -> Result<()> {
    protocol::process::request_realtime_priority(args.realtime_priority)
        .map_err(anyhow::Error::msg)?;
    let run = RunName::new(&format!("bench-{}", std::process::id()))?;
    let protocol = ProtocolConfig {
        num_envs: args.num_envs,
        ..ProtocolConfig::default()
    };
    let layout = args.net.layout()?;
    let node = RunNode::open(&run, Role::Sim, &protocol)?;
    let StepPorts {
        observations,
        actions,
    } = StepPorts::open(&node)?;
    let weights: WeightsOutlet = node.outlet(Stream::Weights, layout.len)?;
    // History 1 keeps these for the actor, which attaches later.
    weights.send_copy(
        WeightsHeader::new(layout.hash, 1, 0),
        &synthetic_params(&layout),
    )?;

    let inference = measure_inference(&layout, &protocol, &args)?;
    let what = format!(
        "{} env(s), actor {:?} batch_norm={}",
        args.num_envs, layout.arch.hidden, layout.arch.batch_norm
    );
    println!(
        "inference alone (in process), {what}: {}",
        summary(inference)
    );
    println!(
        "the sim's side (this process) and the actor: {}",
        protocol::process::describe(args.realtime_priority)
    );
    let mut actor = spawn_actor(&run, &args)?;
    let result: Result<()> = args.busy_processes.iter().try_for_each(|&busy| {
        let load = BusyLoad::start(busy)?;
        let rtt = measure(&observations, &actions, &weights, &mut actor, &args);
        drop(load);
        println!(
            "round trip obs -> action through iceoryx2, event-driven, {what}, {busy} busy process(es), load {}: {}",
            protocol::process::load_average().map_or("?".into(), |l| l.to_string()),
            summary(rtt?)
        );
        Ok(())
    });
    stop_actor(&mut actor)?;
    result?;
    drop((observations, actions, weights));
    drop(node);
    Ok(())
}

/// Processes that spin until stopped: other work on the machine, each in its own session (so in its own
/// scheduling group, as a build or another user's job would be) and on the default scheduler.
struct BusyLoad {
    children: Vec<Child>,
}

impl BusyLoad {
    fn start(n: usize) -> Result<Self> {
        let exe =
            std::env::current_exe().context("cannot find this executable to spawn busy loops")?;
        let mut load = Self {
            children: Vec::new(),
        };
        for _ in 0..n {
            let mut command = Command::new(&exe);
            command
                .arg("busy-loop")
                .stdin(Stdio::null())
                .stdout(Stdio::null());
            // SAFETY: setsid is async-signal-safe and touches nothing of the parent's.
            unsafe {
                command.pre_exec(|| {
                    if libc::setsid() < 0 {
                        return Err(std::io::Error::last_os_error());
                    }
                    Ok(())
                });
            }
            load.children
                .push(command.spawn().context("cannot spawn a busy loop")?);
        }
        Ok(load)
    }
}

impl Drop for BusyLoad {
    fn drop(&mut self) {
        for child in &mut self.children {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// `actor-proc busy-loop`.
pub fn busy_loop() -> Result<()> {
    let mut x = 0u64;
    loop {
        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
    }
}

/// `n=.. p50=.. p99=.. p99.9=.. max=.. mean=..` in microseconds.
fn summary(mut samples: Vec<Duration>) -> String {
    samples.sort_unstable();
    let us = |q: f64| {
        samples[((samples.len() as f64 * q) as usize).min(samples.len() - 1)].as_secs_f64() * 1e6
    };
    let mean = samples.iter().map(Duration::as_secs_f64).sum::<f64>() / samples.len() as f64 * 1e6;
    format!(
        "n={} p50={:.1} us p99={:.1} us p99.9={:.1} us max={:.1} us mean={:.1} us",
        samples.len(),
        us(0.50),
        us(0.99),
        us(0.999),
        us(1.0),
        mean
    )
}

/// The policy's forward pass alone, with the same weights and batch, to separate inference from transport.
fn measure_inference(
    layout: &PolicyLayout,
    protocol: &ProtocolConfig,
    args: &BenchArgs,
) -> Result<Vec<Duration>> {
    let observation_len = protocol.observation_len;
    let mut brain = Brain::new(layout.clone(), args.num_envs, observation_len, 0, false)?;
    let params = synthetic_params(layout);
    // Sealed as an outlet seals what it sends, or the brain refuses the weights as torn.
    let mut header = WeightsHeader::new(layout.hash, 1, 0);
    protocol::Seal::seal(&mut header, &params);
    brain.load_weights(&header, &params)?;
    let records: Vec<ObservationRecord> = (0..args.num_envs)
        .map(|i| ObservationRecord {
            env_id: i as u32,
            step: 0,
            observation: vec![0.1; observation_len],
        })
        .collect();
    let words = protocol.shape().encode_observations(&records);
    let observations = protocol.shape().observations(&words);
    let mut actions = vec![ActionRecord::default(); args.num_envs];
    let mut samples = Vec::with_capacity(args.iterations);
    for i in 0..args.warmup + args.iterations {
        let t0 = Instant::now();
        brain.act(observations, false, &mut actions)?;
        if i >= args.warmup {
            samples.push(t0.elapsed());
        }
    }
    Ok(samples)
}

/// Weights of the right layout with unit normalisation statistics, so inference does real arithmetic.
fn synthetic_params(layout: &PolicyLayout) -> Vec<f32> {
    let mut params: Vec<f32> = (0..layout.len)
        .map(|i| ((i * 7919 % 1000) as f32 / 1000.0 - 0.5) * 0.1)
        .collect();
    for t in &layout.tensors {
        if t.name.ends_with(".var") || t.name.ends_with(".scale") {
            params[t.offset..t.offset + t.len()].fill(1.0);
        }
    }
    params
}

fn spawn_actor(run: &RunName, args: &BenchArgs) -> Result<Child> {
    let exe = std::env::current_exe().context("cannot find this executable to spawn the actor")?;
    Command::new(exe)
        .arg("serve")
        .args([
            "--run",
            run.as_str(),
            "--num-envs",
            &args.num_envs.to_string(),
        ])
        .args(args.net.to_args())
        .args(["--realtime-priority", &args.realtime_priority.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .context("cannot spawn actor-proc serve")
}

fn measure(
    observations: &ObservationOutlet,
    actions: &ActionInlet,
    weights: &WeightsOutlet,
    actor: &mut Child,
    args: &BenchArgs,
) -> Result<Vec<Duration>> {
    if !observations.wait_for_receivers(1, ATTACH_TIMEOUT) {
        match actor.try_wait()? {
            Some(status) => bail!("the actor exited before attaching: {status}"),
            None => bail!("the actor did not attach within {ATTACH_TIMEOUT:?}"),
        }
    }
    weights.deliver_history()?;
    let observation_len = observations.shape().observation_len();
    // Filled and copied per record, as the sim writes the observation its env produced.
    let mut observation = vec![0.0; observation_len];
    let mut rtt = Vec::with_capacity(args.iterations);
    let mut seq = 0u64;
    let mut measured_from = None;
    while rtt.len() < args.iterations {
        if measured_from.is_none() {
            weights.deliver_history()?;
        }
        let t0 = Instant::now();
        observations.send_observations(args.num_envs, BatchHeader::new(seq), |i, mut r| {
            for (k, v) in observation.iter_mut().enumerate() {
                *v = ((seq as usize + k + i) % observation_len) as f32 * 0.1 - 0.5;
            }
            r.write(i as u32, seq, &observation);
        })?;
        let Some(sample) = actions.receive_within(ANSWER_TIMEOUT)? else {
            bail!("no answer to batch {seq} within {ANSWER_TIMEOUT:?}");
        };
        let elapsed = t0.elapsed();
        let header = *sample.user_header();
        if header.seq != seq || sample.payload().len() != args.num_envs {
            bail!(
                "answer {} with {} actions to batch {seq}",
                header.seq,
                sample.payload().len()
            );
        }
        let weights_version = header.weights_version;
        seq += 1;
        // Measure only once the actor infers with the published weights, after the warm-up.
        if weights_version == 1 && measured_from.is_none() {
            measured_from = Some(seq + args.warmup as u64);
        }
        if measured_from.is_some_and(|from| seq > from) {
            rtt.push(elapsed);
        } else if measured_from.is_none() && seq > WEIGHTS_PICKUP_BATCHES {
            bail!("the actor still acts without the published weights after {seq} batches");
        }
    }
    Ok(rtt)
}

fn stop_actor(actor: &mut Child) -> Result<()> {
    if actor.try_wait()?.is_none() {
        // SIGTERM, the clean stop; std only offers SIGKILL.
        // SAFETY: kill(2) on our own child's pid, which `wait` below has not reaped yet.
        if unsafe { libc::kill(actor.id() as libc::pid_t, libc::SIGTERM) } != 0 {
            bail!(
                "cannot signal the actor: {}",
                std::io::Error::last_os_error()
            );
        }
    }
    let status = actor.wait()?;
    if !status.success() {
        bail!("the actor did not stop cleanly: {status}");
    }
    Ok(())
}
