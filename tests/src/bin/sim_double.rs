//! A stand-in simulator for the pipeline tests: sends observation batches one at a time on a run and checks that
//! each answer is the actor's action batch for it (same sequence number, env ids and steps).
//!
//! `sim-double --run R [--num-envs N] [--batches K] [--speak-protocol-version V]` (K = 0: until killed). Prints `answered <k>` every 10
//! batches and `done: answered <K>` at the end; exits non-zero on a wrong or missing answer.

use std::time::Duration;

use anyhow::{Context, Result, bail};
use shared::protocol::{
    ActionInlet, BatchHeader, ObservationOutlet, PROTOCOL_VERSION, ProtocolConfig, Role, RunName,
    RunNode, Stream,
};

const ATTACH_TIMEOUT: Duration = Duration::from_secs(20);
const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);
const REPORT_EVERY: u64 = 10;

struct Args {
    run: String,
    num_envs: usize,
    batches: u64,
    /// Claim another protocol version (to test that peers refuse it).
    protocol_version: u32,
}

fn parse() -> Result<Args> {
    let mut args = Args {
        run: String::new(),
        num_envs: 1,
        batches: 0,
        protocol_version: PROTOCOL_VERSION,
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
    let observations: ObservationOutlet = node.outlet(Stream::Observations, args.num_envs)?;
    let actions: ActionInlet = node.inlet(Stream::Actions)?;
    if !observations.wait_for_receivers(1, ATTACH_TIMEOUT) {
        bail!("no actor attached within {ATTACH_TIMEOUT:?}");
    }
    let mut seq = 0u64;
    while args.batches == 0 || seq < args.batches {
        step(&observations, &actions, seq, args.num_envs)?;
        seq += 1;
        if seq % REPORT_EVERY == 0 {
            println!("answered {seq}");
        }
    }
    println!("done: answered {seq}");
    Ok(())
}

fn step(
    observations: &ObservationOutlet,
    actions: &ActionInlet,
    seq: u64,
    num_envs: usize,
) -> Result<()> {
    observations.send_with(num_envs, BatchHeader::new(seq), |records| {
        for (i, r) in records.iter_mut().enumerate() {
            r.env_id = i as u32;
            r.step = seq;
            r.observation[0] = seq as f32 * 1e-3;
        }
    })?;
    let Some(sample) = actions.receive_within(ANSWER_TIMEOUT)? else {
        bail!("no answer to batch {seq} within {ANSWER_TIMEOUT:?}");
    };
    let header = sample.user_header();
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
    Ok(())
}
