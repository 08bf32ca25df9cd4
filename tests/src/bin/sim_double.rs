//! A stand-in simulator for the pipeline tests: sends observation batches one at a time on a run and checks that
//! each answer is the actor's action batch for it (same sequence number, env ids and steps).
//!
//! `sim-double --run R [--num-envs N] [--batches K] [--speak-protocol-version V]` (K = 0: until killed). Prints `answered <k>` every 10
//! batches and `done: answered <K>` at the end; exits non-zero on a wrong or missing answer. `--interval-ms`
//! paces it. When the actor dies holding a batch, the batch goes again to the actor that replaces it.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use protocol::{
    ActionInlet, BatchHeader, ObservationOutlet, PROTOCOL_VERSION, ProtocolConfig, ReceiverWatch,
    Role, RunName, RunNode, StepPorts,
};

const ATTACH_TIMEOUT: Duration = Duration::from_secs(20);
const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);
const REPORT_EVERY: u64 = 10;
/// How often a waiting simulator looks for a dead or a new actor.
const POLL: Duration = Duration::from_millis(20);

struct Args {
    run: String,
    num_envs: usize,
    batches: u64,
    /// Claim another protocol version (to test that peers refuse it).
    protocol_version: u32,
    /// Pause between batches.
    interval_ms: u64,
}

fn parse() -> Result<Args> {
    let mut args = Args {
        run: String::new(),
        num_envs: 1,
        batches: 0,
        protocol_version: PROTOCOL_VERSION,
        interval_ms: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let value = it.next().with_context(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--run" => args.run = value,
            "--num-envs" => {
                args.num_envs = value
                    .parse()
                    .with_context(|| format!("--num-envs {value:?}"))?
            }
            "--batches" => {
                args.batches = value
                    .parse()
                    .with_context(|| format!("--batches {value:?}"))?
            }
            "--speak-protocol-version" => {
                args.protocol_version = value
                    .parse()
                    .with_context(|| format!("--speak-protocol-version {value:?}"))?
            }
            "--interval-ms" => {
                args.interval_ms = value
                    .parse()
                    .with_context(|| format!("--interval-ms {value:?}"))?
            }
            other => bail!("unknown flag {other:?}"),
        }
    }
    if args.run.is_empty() {
        bail!("--run is required");
    }
    Ok(args)
}

fn main() -> Result<()> {
    let args = parse()?;
    let run = RunName::new(&args.run)?;
    let protocol = ProtocolConfig {
        num_envs: args.num_envs,
        ..ProtocolConfig::default()
    };
    let node = RunNode::open_speaking(&run, Role::Sim, &protocol, args.protocol_version)?;
    let StepPorts {
        observations,
        actions,
    } = StepPorts::open(&node)?;
    let mut sim = SimDouble {
        observations,
        actions,
        watch: ReceiverWatch::new(),
        num_envs: args.num_envs,
        node,
    };
    if !sim.observations.wait_for_receivers(1, ATTACH_TIMEOUT) {
        bail!("no actor attached within {ATTACH_TIMEOUT:?}");
    }
    sim.watch.newcomers(&sim.observations);
    let mut seq = 0u64;
    while args.batches == 0 || seq < args.batches {
        sim.step(seq)?;
        seq += 1;
        if seq.is_multiple_of(REPORT_EVERY) {
            println!("answered {seq}");
        }
        std::thread::sleep(Duration::from_millis(args.interval_ms));
    }
    println!("done: answered {seq}");
    Ok(())
}

struct SimDouble {
    observations: ObservationOutlet,
    actions: ActionInlet,
    watch: ReceiverWatch,
    num_envs: usize,
    node: RunNode,
}

impl SimDouble {
    fn send(&self, seq: u64) -> Result<()> {
        let mut observation = vec![0.0; self.observations.shape().observation_len()];
        observation[0] = seq as f32 * 1e-3;
        self.observations
            .send_observations(self.num_envs, BatchHeader::new(seq), |i, mut r| {
                r.write(i as u32, seq, &observation)
            })?;
        Ok(())
    }

    /// Sends batch `seq` and checks its answer. An actor that died holding the batch is cleaned up and the batch
    /// goes again to its replacement.
    fn step(&mut self, seq: u64) -> Result<()> {
        self.send(seq)?;
        let deadline = Instant::now() + ANSWER_TIMEOUT;
        let mut resent = false;
        loop {
            if let Some(sample) = self.actions.receive_within(POLL)? {
                let header = sample.user_header();
                if resent && header.seq < seq {
                    continue; // the dead actor's answer, sent just before it died
                }
                if header.seq != seq {
                    bail!(
                        "answer to batch {} while waiting for batch {seq}",
                        header.seq
                    );
                }
                for (i, a) in sample.payload().iter().enumerate() {
                    if a.env_id != i as u32 || a.step != seq {
                        bail!(
                            "batch {seq} slot {i}: answer for env {} step {}",
                            a.env_id,
                            a.step
                        );
                    }
                }
                return Ok(());
            }
            if Instant::now() > deadline {
                bail!("no answer to batch {seq} within {ANSWER_TIMEOUT:?}");
            }
            self.node.cleanup_dead_peers();
            if self.watch.newcomers(&self.observations) {
                println!("resent batch {seq} to a new actor");
                self.send(seq)?;
                resent = true;
            }
        }
    }
}
