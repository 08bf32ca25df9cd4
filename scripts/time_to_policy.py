#!/usr/bin/env python3
"""The time-to-policy benchmark of scripts/time_to_policy.sh (which documents it)."""
import argparse
import json
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROGRESS = re.compile(r"env_steps (\d+)/\d+ .* elapsed (?:(\d+)h)?(?:(\d+)m)?(\d+)s")
TARGETS = {0.15: 0.97, 0.10: 0.90}


def cpu_model():
    for line in open("/proc/cpuinfo"):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown CPU"


def elapsed_at(log_text):
    """(env steps, training seconds) of every progress line of a learner log, runs resumed included. A resumed
    learner carries its elapsed time on; should one start again from zero, its seconds are added to the last.

    >>> line = "progress: env_steps {}/100000 (1%) episodes 1 | 9 env steps/s | elapsed {} ETA 1m"
    >>> elapsed_at("\\n".join([line.format(1000, "50s"), line.format(2000, "1m40s"), "resumed from step 2000",
    ...                        line.format(3000, "2m30s"), "resumed from step 3000", line.format(4000, "40s")]))
    [(1000, 50.0), (2000, 100.0), (3000, 150.0), (4000, 190.0)]
    """
    points, offset, last, resumed = [], 0.0, 0.0, False
    for line in log_text.splitlines():
        if "resumed from" in line:
            resumed = True
        m = PROGRESS.search(line)
        if m:
            h, mi, s = (int(g) if g else 0 for g in m.groups()[1:])
            seconds = 3600 * h + 60 * mi + s
            if resumed and offset + seconds < last:
                offset = last
            resumed = False
            last = offset + seconds
            points.append((int(m.group(1)), last))
    return points


def seconds_at(points, step):
    """Training seconds when the run reached `step` env steps (linear between progress lines).

    >>> seconds_at([(1000, 50.0), (2000, 100.0), (4000, 190.0)], 3000)
    145.0
    >>> seconds_at([(1000, 50.0), (2000, 100.0)], 2000)
    100.0
    """
    before = [p for p in points if p[0] <= step]
    after = [p for p in points if p[0] >= step]
    if not before or not after:
        return points[-1][1] if points else float("nan")
    (s0, t0), (s1, t1) = before[-1], after[0]
    return t0 if s1 == s0 else t0 + (t1 - t0) * (step - s0) / (s1 - s0)


def success_rate(eval_json, d_th):
    """SR of setting (i)'s runs at `d_th` (goals weighted); an evaluation without such runs is an error."""
    runs = [r for r in json.load(open(eval_json))["runs"]
            if r["run"]["setting"] == "seen" and abs(r["run"]["d_th"] - d_th) < 1e-9]
    if not runs:
        sys.exit(f"time_to_policy: {eval_json} has no run of setting (i) at d_th {d_th} m")
    goals = sum(r["summary"]["goals"] for r in runs)
    return sum(r["summary"]["success_rate"] * r["summary"]["goals"] for r in runs) / max(goals, 1)


def meets(rates):
    """Whether SRs per radius reach every target.

    >>> meets({0.15: 0.97, 0.10: 0.90}), meets({0.15: 0.99, 0.10: 0.89})
    (True, False)
    """
    return all(rates[d] >= t for d, t in TARGETS.items())


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--run-dir")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--every", type=int, default=10_000)
    p.add_argument("--eval-steps", type=int, default=100_000)
    p.add_argument("--from", dest="start", type=int, default=0,
                   help="evaluate only the snapshots from this many env steps on")
    p.add_argument("--average", type=int, default=0,
                   help="also evaluate, at each snapshot, the mean of the last K snapshots' weights")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                   help="a config override of the training (a new run only: a resumed run keeps its config)")
    p.add_argument("--bin-dir")
    a = p.parse_args()
    if a.every <= 0 or a.steps < a.every or a.eval_steps <= 0 or a.average < 0 or a.average == 1:
        sys.exit("time_to_policy: --every must be positive, --steps at least --every, --eval-steps positive, "
                 "--average 0 (none) or 2 or more")
    run_dir = a.run_dir or os.path.join("runs", f"ttp-{a.seed}")
    bin_args = ["--bin-dir", a.bin_dir] if a.bin_dir else []
    sets = ["--set", f"learner.total_steps={a.steps}"]
    if os.path.exists(os.path.join(run_dir, "checkpoint.safetensors")):
        train = ["bash", "scripts/train.sh", "--resume", run_dir, *sets]
    else:
        overrides = [arg for o in a.overrides for arg in ("--set", o)]
        train = ["bash", "scripts/train.sh", "--preset", "quick", "--run-dir", run_dir, "--set",
                 f"learner.seed={a.seed}", "--set", f"pipeline.checkpoint_interval={a.every}", *overrides, *sets]
    stats = os.path.join(run_dir, "learner_stats.json")
    done = os.path.exists(stats) and json.load(open(stats)).get("env_steps", 0) >= a.steps
    if not done:
        print(f"time_to_policy: {' '.join(train)}", file=sys.stderr)
        status = subprocess.run(train + ["--check-steps", "0", *bin_args], cwd=ROOT).returncode
        if status != 0:
            sys.exit(f"time_to_policy: training stopped (status {status}); run the same command again to resume it")

    log = open(os.path.join(run_dir, "learner.log")).read()
    points = elapsed_at(log)
    kernel = re.search(r"matrix products in ([^;,]+)", log)
    snapshots = sorted(int(m.group(1)) for f in os.listdir(os.path.join(run_dir, "policies"))
                       if (m := re.fullmatch(r"policy-(\d+)\.safetensors", f)))
    release = a.bin_dir or os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"), "release")
    kinds = ["snapshot"] + ([f"mean of the last {a.average}"] if a.average >= 2 else [])
    rows, first = [], {}
    for i, step in enumerate(snapshots):
        if step < a.start:
            continue
        rates = {"snapshot": evaluate(a, run_dir, f"policy-{step}", step)}
        if len(kinds) > 1 and i + 1 >= a.average:
            window = snapshots[i + 1 - a.average:i + 1]
            name = subprocess.run([os.path.join(release, "sim-proc"), "selection", "average", "--run", run_dir,
                                   "--snapshots", ",".join(map(str, window))],
                                  cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()
            rates[kinds[1]] = evaluate(a, run_dir, name, step)
        rows.append((step, seconds_at(points, step), rates))
        for kind, r in rates.items():
            if kind not in first and meets(r):
                first[kind] = rows[-1]
        if len(first) == len(kinds):
            break

    print(f"\nCPU: {cpu_model()}, {os.cpu_count()} cores; matrix products in {kernel.group(1) if kernel else '?'}; "
          f"run {run_dir} (seed {a.seed}); setting (i), {a.eval_steps} env steps per run; snapshots from "
          f"{a.start} env steps on\n")
    header = "".join(f" {k}: SR % 0.15 / 0.10 m |" for k in kinds)
    print(f"| env steps | training time |{header}")
    print("|---|---|" + "---|" * len(kinds))
    for step, secs, rates in rows:
        cells = ""
        for k in kinds:
            r = rates.get(k)
            good = r is not None and meets(r)
            cells += (" - |" if r is None else
                      f" {'**' if good else ''}{100 * r[0.15]:.1f} / {100 * r[0.10]:.1f}{'**' if good else ''} |")
        print(f"| {step} | {secs / 60:.1f} min |{cells}")
    print()
    for k in kinds:
        if k in first:
            print(f"time to policy ({k}): {first[k][1] / 60:.1f} min of training, {first[k][0]} env steps")
        else:
            print(f"time to policy ({k}): not reached within {a.steps} env steps (resume with a larger --steps)")


def evaluate(a, run_dir, name, step):
    """SR at each target radius of the policy RUN_DIR/policies/<name>.safetensors on setting (i); an evaluation
    done before is read again."""
    rates = {}
    # Setting (i) runs at the first of eval.d_th_values (the others are setting (iv)'s), so one evaluation per
    # radius.
    for d_th in TARGETS:
        sub = str(step) if name.startswith("policy-") else os.path.join(str(step), name)
        out = os.path.join(run_dir, "ttp-eval", sub, f"d_th-{d_th:.2f}")
        result = os.path.join(out, "eval.json")
        if not os.path.exists(result):
            print(f"time_to_policy: evaluating {name} at {step} env steps, d_th {d_th} m", file=sys.stderr)
            cmd = ["bash", "scripts/eval.sh", os.path.join(run_dir, "policies", f"{name}.safetensors"),
                   "--config", os.path.join(run_dir, "config.toml"), "--settings", "i", "--steps",
                   str(a.eval_steps), "--out", out, "--set", f"eval.d_th_values=[{d_th}]"]
            if subprocess.run(cmd, cwd=ROOT, stdout=subprocess.DEVNULL).returncode != 0:
                sys.exit(f"time_to_policy: the evaluation of {name} failed; its logs are in {out}")
        rates[d_th] = success_rate(result, d_th)
    return rates

if __name__ == "__main__":
    main()
