"""Compares python/maneuvernet_policy.py with the Rust forward pass, for learner-proc/tests/python_policy.rs.

    compare_policy.py DIR [DIR ...]   each DIR holds policy.safetensors and what Rust computed from it, as raw
                                      little-endian float32: obs.f32 (the observations), noise.f32 (the standard
                                      normal eps of the stochastic actions), features.f32 (the network's input),
                                      head.f32 (mean, then clipped log_std), det.f32 and sto.f32 (the actions).
    compare_policy.py --refusals FILE checks that broken copies of a good policy file, and bad observations, are
                                      refused with a ValueError naming what is wrong.

Prints every stage's largest absolute difference and how many values are bit for bit equal, then
`max_abs_diff=X` over all actions, and exits 1 when an action differs by more than 1e-6, or when a raw-feature
policy's head is not bitwise equal (no transcendental function is involved there, so the summation order alone
decides). Prints `refusals: N checks passed` in the second mode.
"""

import json
import os
import sys
import zlib

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from maneuvernet_policy import Policy  # noqa: E402

TOL = 1e-6


def read_f32(path, cols):
    return np.fromfile(path, dtype="<f4").astype(np.float32).reshape(-1, cols)


def stage(name, got, want):
    diff = np.abs(got.astype(np.float64) - want.astype(np.float64))
    same = int(np.sum(got == want))
    worst = float(diff.max()) if diff.size else 0.0
    print(f"  {name:<22} max |diff| {worst:.3g}   bitwise {same}/{want.size}")
    return worst, same == want.size


def compare(d):
    policy = Policy.load(os.path.join(d, "policy.safetensors"))
    k = policy.action_dim
    obs = read_f32(os.path.join(d, "obs.f32"), policy.input_len)
    noise = read_f32(os.path.join(d, "noise.f32"), k)
    features = read_f32(os.path.join(d, "features.f32"), policy.arch["obs_dim"])
    head = read_f32(os.path.join(d, "head.f32"), 2 * k)
    det = read_f32(os.path.join(d, "det.f32"), k)
    sto = read_f32(os.path.join(d, "sto.f32"), k)
    a = policy.arch
    print(
        f"{os.path.basename(d.rstrip('/'))}: {len(obs)} observations, {policy.feature_mode} features, hidden "
        f"{a['hidden']}, batch_norm {a['batch_norm']}, log_std [{a['log_std_min']}, {a['log_std_max']}]"
    )
    stage("features", policy.features(obs), features)
    mean, log_std = policy.forward(obs)
    _, head_bitwise = stage("head (exact order)", np.concatenate([mean, log_std], axis=1), head)
    worst = 0.0
    w, _ = stage("deterministic", policy.act(obs), det)
    worst = max(worst, w)
    w, _ = stage("stochastic", policy.act(obs, deterministic=False, noise=noise), sto)
    worst = max(worst, w)
    mean_f, log_std_f = policy.forward(obs, exact=False)
    stage("head (matmul)", np.concatenate([mean_f, log_std_f], axis=1), head)
    fast_det, _ = stage("deterministic (matmul)", policy.act(obs, exact=False), det)
    fast_sto, _ = stage("stochastic (matmul)", policy.act(obs, deterministic=False, noise=noise, exact=False), sto)
    lo, hi = np.float32(a["log_std_min"]), np.float32(a["log_std_max"])
    print(
        f"  log_std clipped low {int(np.sum(head[:, k:] == lo))}, high {int(np.sum(head[:, k:] == hi))}; "
        f"|action| > 0.999: {int(np.sum(np.abs(det) > 0.999))} of {det.size}"
    )
    ok = worst <= TOL
    if policy.feature_mode == "raw" and not head_bitwise:
        print("  FAIL: a raw-feature head must be bitwise equal to Rust's")
        ok = False
    if worst > TOL:
        print(f"  FAIL: an action differs by {worst:.3g} > {TOL}")
    return worst, max(fast_det, fast_sto), ok


def write_safetensors(tensors, meta):
    """tensors: name -> (dtype, shape, bytes)."""
    header, offset, body = {}, 0, b""
    for name, (dtype, shape, data) in tensors.items():
        header[name] = {"dtype": dtype, "shape": shape, "data_offsets": [offset, offset + len(data)]}
        offset += len(data)
        body += bytes(data)
    header["__metadata__"] = meta
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    return len(text).to_bytes(8, "little") + text + body


def refusals(path):
    from maneuvernet_policy import _read_safetensors

    with open(path, "rb") as f:
        good = f.read()
    tensors, meta = _read_safetensors(good, path)
    tensors = {n: (t[0], t[1], bytes(t[2])) for n, t in tensors.items()}
    policy = Policy.from_bytes(write_safetensors(tensors, meta))
    arch = json.loads(meta["arch"])

    def forged(change, checksums=True):
        """A file changed by `change`; with `checksums`, a consistent one (its checksums of what it holds)."""
        t, m = dict(tensors), dict(meta)
        change(t, m)
        if checksums and "tensor_crc32" in m:
            m["tensor_crc32"] = json.dumps({n: f"{zlib.crc32(v[2]) & 0xFFFFFFFF:08x}" for n, v in t.items()})
        return write_safetensors(t, m)

    def set_values(name, fill):
        def change(t, m):
            dtype, shape, data = t[name]
            values = np.frombuffer(data, dtype="<f4").copy()
            fill(values)
            t[name] = (dtype, shape, values.astype("<f4").tobytes())

        return change

    def overwrite_32_bytes(t, m):
        dtype, shape, data = t["fc1.weight"]
        t["fc1.weight"] = (dtype, shape, data[:8] + b"\x7f" * 32 + data[40:])

    def with_arch(**kw):
        return lambda t, m: m.__setitem__("arch", json.dumps({**arch, **kw}))

    def nan_in(name):
        def change(t, m):
            dtype, shape, data = t[name]
            values = np.frombuffer(data, dtype="<f4").copy()
            values[len(values) // 2] = np.nan
            t[name] = (dtype, shape, values.tobytes())

        return change

    bad_obs = np.zeros((3, policy.input_len))
    bad_obs[2, 5] = np.inf
    cases = [
        ("unknown feature mode 'polar'", lambda: Policy.from_bytes(forged(with_arch(features="polar")))),
        ("tensor `head.bias` is missing", lambda: Policy.from_bytes(forged(lambda t, m: t.pop("head.bias")))),
        ("`layout_hash`", lambda: Policy.from_bytes(forged(lambda t, m: m.__setitem__("layout_hash", "0x1")))),
        ("`layout_hash`", lambda: Policy.from_bytes(forged(with_arch(bn_eps=arch["bn_eps"] * 2)))),
        ("`arch.obs_dim`", lambda: Policy.from_bytes(forged(with_arch(features="egocentric", obs_dim=14)))),
        (
            "tensor `fc1.bias` has dtype F64",
            lambda: Policy.from_bytes(forged(lambda t, m: t.__setitem__("fc1.bias", ("F64",) + t["fc1.bias"][1:]))),
        ),
        ("tensor `fc1.weight` holds a non-finite value", lambda: Policy.from_bytes(forged(nan_in("fc1.weight")))),
        (
            "tensor `fc1.weight` does not match its checksum",
            lambda: Policy.from_bytes(forged(overwrite_32_bytes, checksums=False)),
        ),
        (
            "above 1e6 in magnitude",
            lambda: Policy.from_bytes(forged(set_values("head.weight", lambda v: v.fill(3.4e38)))),
        ),
        (
            "metadata `observation`",
            lambda: Policy.from_bytes(forged(lambda t, m: m.__setitem__("observation", "[]"))),
        ),
        ("metadata `format`", lambda: Policy.from_bytes(forged(lambda t, m: m.__setitem__("format", "other")))),
        ("not a readable safetensors file", lambda: Policy.from_bytes(good[:100])),
        ("observation has 13 values", lambda: policy.act(np.zeros(13))),
        ("at row 2 index 5", lambda: policy.act(bad_obs)),
        ("must be 1-D (one) or 2-D", lambda: policy.act(np.zeros((2, 2, policy.input_len)))),
    ]
    if "bn1.var" in tensors:

        def negative(v):
            v[1] = -0.5

        cases.append(
            ("tensor `bn1.var` holds -0.5 at index 1: not a positive running variance",
             lambda: Policy.from_bytes(forged(set_values("bn1.var", negative)))),
        )
    failed = 0
    for expected, run in cases:
        try:
            run()
        except ValueError as e:
            if expected not in str(e):
                print(f"  FAIL: expected an error containing {expected!r}, got: {e}")
                failed += 1
            continue
        print(f"  FAIL: expected an error containing {expected!r}, got none")
        failed += 1
    print(f"refusals: {len(cases) - failed} checks passed, {failed} failed")
    return failed == 0


def main(argv):
    if argv[:1] == ["--refusals"]:
        return 0 if refusals(argv[1]) else 1
    worst, fast, ok = 0.0, 0.0, True
    for d in argv:
        w, f, good = compare(d)
        worst, fast, ok = max(worst, w), max(fast, f), ok and good
    print(f"matmul_max_abs_diff={fast:.3g}")
    print(f"max_abs_diff={worst:.3g}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
