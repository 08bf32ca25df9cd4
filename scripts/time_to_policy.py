#!/usr/bin/env python3
"""The time-to-policy benchmark of scripts/time_to_policy.sh (which documents it)."""
import argparse
import json
import os
import re
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# The learner writes "50s", "1m40s" and, past an hour, "2h06m" (no seconds).
PROGRESS = re.compile(r"env_steps (\d+)/\d+ .* elapsed (?:(\d+)h)?(?:(\d+)m)?(?:(\d+)s)?")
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
    >>> elapsed_at(line.format(5000, "2h06m"))
    [(5000, 7560.0)]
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


def curve_svg(rows, kind, title):
    """The deterministic SR at each target radius against env steps, with the targets drawn as dashed lines: an
    SVG document.

    >>> svg = curve_svg([(100000, 60.0, {"snapshot": {0.15: 0.5, 0.10: 0.4}}),
    ...                  (200000, 120.0, {"snapshot": {0.15: 0.98, 0.10: 0.91}})], "snapshot", "a & b")
    >>> svg.count("<polyline"), svg.count("stroke-dasharray"), "a &amp; b" in svg
    (2, 2, True)
    """
    width, height, left, right, top, bottom = 640, 360, 60, 150, 30, 45
    steps = [r[0] for r in rows]
    lo, hi = 0, max(steps)
    x = lambda s: left + (width - left - right) * (s - lo) / max(hi - lo, 1)
    y = lambda sr: top + (height - top - bottom) * (1.0 - sr)
    esc = lambda t: t.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
           f'font-size="12"><rect width="100%" height="100%" fill="white"/>',
           f'<text x="{left}" y="18" font-size="13">{esc(title)}</text>']
    for sr in (0.0, 0.25, 0.5, 0.75, 1.0):
        out.append(f'<line x1="{left}" x2="{width - right}" y1="{y(sr):.1f}" y2="{y(sr):.1f}" stroke="#ddd"/>'
                   f'<text x="{left - 6}" y="{y(sr) + 4:.1f}" text-anchor="end">{100 * sr:.0f} %</text>')
    for s in steps:
        out.append(f'<text x="{x(s):.1f}" y="{height - bottom + 16}" text-anchor="middle">{s // 1000}k</text>')
    out.append(f'<text x="{(left + width - right) / 2}" y="{height - 8}" text-anchor="middle">env steps</text>')
    for (d_th, target), colour in zip(TARGETS.items(), ("#1f77b4", "#d62728")):
        points = " ".join(f"{x(s):.1f},{y(r[kind][d_th]):.1f}" for s, _, r in rows if kind in r)
        out.append(f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="2"/>')
        out.append(f'<line x1="{left}" x2="{width - right}" y1="{y(target):.1f}" y2="{y(target):.1f}" '
                   f'stroke="{colour}" stroke-dasharray="5,4"/>')
        label_y = y(target) + (-6 if d_th == 0.15 else 14)
        out.append(f'<text x="{width - right + 6}" y="{label_y:.1f}" fill="{colour}">SR at {d_th:.2f} m '
                   f'(target {100 * target:.0f} %)</text>')
    out.append("</svg>")
    return "\n".join(out) + "\n"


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
    p.add_argument("--preset", default="quick", help="the preset a new run trains (configs/<preset>.toml)")
    p.add_argument("--curve", action="store_true",
                   help="evaluate every snapshot (a learning curve), not only up to the first that meets the target")
    p.add_argument("--bin-dir")
    a = p.parse_args()
    if a.every <= 0 or a.steps < a.every or a.eval_steps <= 0 or a.average < 0 or a.average == 1:
        sys.exit("time_to_policy: --every must be positive, --steps at least --every, --eval-steps positive, "
                 "--average 0 (none) or 2 or more")
    if not os.path.exists(os.path.join(ROOT, "configs", f"{a.preset}.toml")):
        sys.exit(f"time_to_policy: no preset '{a.preset}' (configs/{a.preset}.toml does not exist)")
    run_dir = a.run_dir or os.path.join("runs", f"ttp-{a.seed}")
    bin_args = ["--bin-dir", a.bin_dir] if a.bin_dir else []
    sets = ["--set", f"learner.total_steps={a.steps}"]
    if os.path.exists(os.path.join(run_dir, "checkpoint.safetensors")):
        train = ["bash", "scripts/train.sh", "--resume", run_dir, *sets]
    else:
        overrides = [arg for o in a.overrides for arg in ("--set", o)]
        train = ["bash", "scripts/train.sh", "--preset", a.preset, "--run-dir", run_dir, "--set",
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
        if len(first) == len(kinds) and not a.curve:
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
    if rows:
        figure = os.path.join(run_dir, "ttp-curve.svg")
        with open(figure, "w") as f:
            f.write(curve_svg(rows, "snapshot", f"{run_dir}: deterministic SR on setting (i), {cpu_model()}"))
        print(f"learning curve: {figure}")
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
