"""Run a maneuvernet policy file (``policy.safetensors``) with numpy alone.

The learner exports its actor as a safetensors file (``shared::policy_file`` in the Rust workspace) so that the
actor process and the robot bridge can drive without the learner. This module is the same inference for Python:
for plotting a policy, driving another simulator, or checking a policy on a machine without the Rust build. It
parses the file by hand (8-byte little-endian header length, JSON header, raw little-endian tensors), checks it
as the Rust loader does (format, version, every tensor's CRC-32 checksum in the metadata ``tensor_crc32``, layout
hash, every tensor's name, dtype and shape, and values no trained policy has: non-finite, a magnitude above
``MAX_ABS_VALUE``, a non-positive batch-normalisation variance) and runs
the forward pass of ``shared::policy::Policy``: the input features (raw or egocentric), eval-mode BatchRenorm,
Dense -> ReLU -> BatchRenorm blocks, the head's mean and clipped log_std, and tanh(mean) (deterministic) or
tanh(mean + exp(log_std) * eps) (stochastic).

Arithmetic follows the Rust code operation by operation in float32 (the egocentric features in float64, rounded
to float32, as Rust computes them). With ``exact=True`` (the default) each dense layer sums its products in the
Rust order (bias first, then input 0, 1, ...), so the features, the normalisation, the layers, the head's mean and
the clipped log_std are bit for bit the Rust values. tanh and exp are evaluated in float64 and rounded to float32;
Rust calls the C library's tanhf and expf, which may differ in the last bit, so actions agree within about 2e-7
(learner-proc/tests/python_policy.rs checks 1e-6). ``exact=False`` uses float64 matrix products instead: several
times faster on big batches, but Rust's own float32 rounding then shows (differences up to about 1e-5).

Usage::

    import numpy as np
    from maneuvernet_policy import Policy
    policy = Policy.load("runs/my-run/policy.safetensors")
    action = policy.act(np.zeros(14))  # tanh(mean) for one observation: float32, in [-1, 1]^2
    noisy = policy.act(np.zeros((8, 14)), deterministic=False, rng=np.random.default_rng(0))

``policy.features(obs)`` is the network's input, ``policy.forward(obs)`` the head's (mean, log_std) and
``policy.command(action)`` the targets omega_c (rad/s) and phi_c (rad). From the shell,
``python3 python/maneuvernet_policy.py POLICY OBS...`` prints the deterministic action of one observation (its
values in the order of ``policy.observation_names``: for the paper's layout the 14 values robot x, robot y,
goal x, goal y, ..., yaw, yaw rate); ``--stochastic [--seed N]`` samples, ``--command`` also prints the targets.
A policy of another observation layout (metadata ``arch.observation``, a list of fields) runs the same way.
"""

from __future__ import annotations

import json
import sys
import warnings
import zlib

import numpy as np

__all__ = ["Policy", "FORMAT_NAME", "FORMAT_VERSION", "OBS_NAMES", "FIELDS", "FEATURE_MODES"]

FORMAT_NAME = "maneuvernet-policy"
# Version 2 adds the tensors' checksums; version 1 files (without them) are read with a warning.
FORMAT_VERSION = 2
READ_VERSIONS = ("1", "2")
# No weight, bias or statistic of a trained policy comes near this (shared::policy_file::MAX_ABS_VALUE).
MAX_ABS_VALUE = 1e6

# The observation's fields and the names of their values (shared::observation::ObsField).
FIELDS = {
    "robot_position": ("robot x", "robot y"),
    "goal_position": ("goal x", "goal y"),
    "wheel_speeds": ("wheel speed FL", "wheel speed FR"),
    "steering_angles": ("steering angle FL", "steering angle FR"),
    "steering_rates": ("steering rate FL", "steering rate FR"),
    "rear_wheel_speeds": ("wheel speed RL", "wheel speed RR"),
    "rear_steering_angles": ("steering angle RL", "steering angle RR"),
    "rear_steering_rates": ("steering rate RL", "steering rate RR"),
    "centre_velocity": ("centre vx", "centre vy"),
    "yaw": ("yaw",),
    "yaw_rate": ("yaw rate",),
}

# The paper's layout (shared::observation::ObservationLayout::paper), the default of a policy file.
PAPER_FIELDS = (
    "robot_position",
    "goal_position",
    "wheel_speeds",
    "steering_angles",
    "steering_rates",
    "centre_velocity",
    "yaw",
    "yaw_rate",
)
OBS_NAMES = tuple(n for f in PAPER_FIELDS for n in FIELDS[f])

# Fields every layout holds (the egocentric features read them).
_REQUIRED = ("robot_position", "goal_position", "yaw")

# The feature modes this module knows.
FEATURE_MODES = ("raw", "egocentric")

_ARCH_KEYS = {
    "obs_dim", "features", "observation", "action_dim", "hidden", "batch_norm", "bn_eps", "log_std_min",
    "log_std_max",
}


def _offsets(fields):
    """field -> (start, length) in an observation of `fields`."""
    out, k = {}, 0
    for f in fields:
        out[f] = (k, len(FIELDS[f]))
        k += len(FIELDS[f])
    return out


def _feature_dim(mode, fields):
    n = sum(len(FIELDS[f]) for f in fields)
    return n if mode == "raw" else n + 2


def _raw(obs, fields):
    return obs.copy()


def _egocentric(obs, fields):
    """shared::features (egocentric) for a batch: float64 arithmetic, each value rounded to float32. First the
    goal in the robot's frame, its distance, the position, cos and sin of the yaw; then every other field in
    layout order, the centre velocity turned into the robot's frame."""
    at = _offsets(fields)
    o = obs.astype(np.float64)
    (r, _), (g, _), (w, _) = at["robot_position"], at["goal_position"], at["yaw"]
    x, y, gx, gy = o[:, r], o[:, r + 1], o[:, g], o[:, g + 1]
    s, c = np.sin(o[:, w]), np.cos(o[:, w])
    dx, dy = gx - x, gy - y
    out = np.empty((obs.shape[0], _feature_dim("egocentric", fields)), dtype=np.float32)
    out[:, 0] = c * dx + s * dy
    out[:, 1] = -s * dx + c * dy
    out[:, 2] = np.hypot(dx, dy)
    out[:, 3] = x
    out[:, 4] = y
    out[:, 5] = c
    out[:, 6] = s
    k = 7
    for f in fields:
        if f in _REQUIRED:
            continue
        start, n = at[f]
        if f == "centre_velocity":
            vx, vy = o[:, start], o[:, start + 1]
            out[:, k] = c * vx + s * vy
            out[:, k + 1] = -s * vx + c * vy
        else:
            out[:, k : k + n] = obs[:, start : start + n]
        k += n
    return out


def _tanh(x):
    """float32 tanh rounded from float64: nearer the C library's tanhf (Rust's) than numpy's float32 tanh."""
    return np.tanh(x.astype(np.float64)).astype(np.float32)


def _exp(x):
    """float32 exp rounded from float64: the C library's expf (Rust's) in all but rare cases."""
    return np.exp(x.astype(np.float64)).astype(np.float32)


_TRANSFORMS = {"raw": _raw, "egocentric": _egocentric}


def _fnv1a64(data: bytes) -> int:
    h = 0xCBF29CE484222325
    for b in data:
        h ^= b
        h = (h * 0x100000001B3) & 0xFFFFFFFFFFFFFFFF
    return h


def _f32_bits(v) -> str:
    return "%08x" % int(np.array(v, dtype=np.float32).view(np.uint32))


def _layout(arch):
    """(name, shape) of every tensor in the order of shared::policy::PolicyLayout, and the layout hash."""
    specs = []

    def bn(k, width):
        for part in ("scale", "bias", "mean", "var"):
            specs.append((f"bn{k}.{part}", [width]))

    if arch["batch_norm"]:
        bn(0, arch["obs_dim"])
    fan_in = arch["obs_dim"]
    for k, width in enumerate(arch["hidden"], start=1):
        specs.append((f"fc{k}.weight", [fan_in, width]))
        specs.append((f"fc{k}.bias", [width]))
        if arch["batch_norm"]:
            bn(k, width)
        fan_in = width
    specs.append(("head.weight", [fan_in, 2 * arch["action_dim"]]))
    specs.append(("head.bias", [2 * arch["action_dim"]]))

    canonical = "maneuvernet-policy-v1;"
    offset = 0
    for name, shape in specs:
        canonical += "%s:[%s]@%d;" % (name, ", ".join(str(d) for d in shape), offset)
        offset += int(np.prod(shape))
    canonical += "eps=%s;log_std=[%s,%s]" % (
        _f32_bits(arch["bn_eps"]),
        _f32_bits(arch["log_std_min"]),
        _f32_bits(arch["log_std_max"]),
    )
    if arch["features"] != "raw":
        canonical += ";features=" + arch["features"]
    if tuple(arch["observation"]) != PAPER_FIELDS:
        canonical += ";observation=[" + ", ".join(arch["observation"]) + "]"
    return specs, "0x%016x" % _fnv1a64(canonical.encode())


def _read_safetensors(data: bytes, origin: str):
    """The tensors (name -> (dtype, shape, bytes)) and the metadata of a safetensors file."""

    def corrupt(why):
        return ValueError(f"policy file {origin} is not a readable safetensors file: {why}")

    if len(data) < 8:
        raise corrupt(f"{len(data)} bytes, shorter than the 8-byte header length")
    n = int.from_bytes(data[:8], "little")
    if n > len(data) - 8:
        raise corrupt(f"header length {n} exceeds the file's {len(data) - 8} remaining bytes")
    try:
        header = json.loads(data[8 : 8 + n].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise corrupt(f"header is not JSON ({e})") from None
    if not isinstance(header, dict):
        raise corrupt("header is not a JSON object")
    metadata = header.pop("__metadata__", None) or {}
    body = memoryview(data)[8 + n :]
    tensors = {}
    for name, info in header.items():
        try:
            dtype, shape, (start, end) = info["dtype"], [int(d) for d in info["shape"]], info["data_offsets"]
        except (KeyError, TypeError, ValueError):
            raise corrupt(f"tensor `{name}` has no dtype, shape and data_offsets") from None
        if not (0 <= start <= end <= len(body)):
            raise corrupt(f"tensor `{name}` data_offsets [{start}, {end}] outside the {len(body)} data bytes")
        tensors[name] = (dtype, shape, body[start:end])
    return tensors, metadata


def _verify_checksums(tensors, meta, version, origin):
    """Every tensor's bytes against its CRC-32 in the metadata `tensor_crc32` (absent in version 1 files)."""
    text = meta.get("tensor_crc32")
    if text is None:
        if version != "1":
            raise ValueError(f"policy file {origin}: metadata `tensor_crc32` is absent (format version {version} has it)")
        warnings.warn(f"policy file {origin} is of format version 1, written before checksums: its tensors cannot be verified")
        return
    try:
        expected = json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"policy file {origin}: metadata `tensor_crc32` is not valid JSON ({e})") from None
    for name, (_, _, raw) in tensors.items():
        got = f"{zlib.crc32(raw) & 0xFFFFFFFF:08x}"
        if name not in expected:
            raise ValueError(f"policy file {origin}: tensor `{name}` has no checksum in the file's metadata")
        if expected[name] != got:
            raise ValueError(
                f"policy file {origin}: tensor `{name}` does not match its checksum (CRC-32 {got}, the file says "
                f"{expected[name]}): the file was damaged after it was written"
            )
    missing = sorted(set(expected) - set(tensors))
    if missing:
        raise ValueError(f"policy file {origin}: tensor `{missing[0]}` has a checksum but is not in the file")


class Policy:
    """A loaded policy file: its architecture, metadata and parameters, and the forward pass."""

    def __init__(self, arch, params, observation_names, actions, origin="<policy>"):
        self.arch = arch
        self.params = params
        self.feature_mode = arch["features"]
        self.fields = tuple(arch["observation"])
        self.observation_names = list(observation_names)
        self.action_names = [a["name"] for a in actions]
        self.action_units = [a["unit"] for a in actions]
        # action * scale is the target omega_c (rad/s) and phi_c (rad), before rate limiting.
        self.action_scale = np.array([a["scale"] for a in actions], dtype=np.float64)
        self.origin = origin
        self.input_len = len(self.observation_names)
        self.action_dim = arch["action_dim"]
        self._transform = _TRANSFORMS[self.feature_mode]
        self._eps = np.float32(arch["bn_eps"])
        self._log_std = (np.float32(arch["log_std_min"]), np.float32(arch["log_std_max"]))

    @classmethod
    def load(cls, path) -> "Policy":
        """Reads and checks a policy file; a ValueError names the key or tensor that is wrong."""
        with open(path, "rb") as f:
            data = f.read()
        return cls.from_bytes(data, origin=str(path))

    @classmethod
    def from_bytes(cls, data: bytes, origin="<bytes>") -> "Policy":
        tensors, meta = _read_safetensors(data, origin)

        def get(key):
            if key not in meta:
                raise ValueError(f"policy file {origin}: metadata `{key}` is absent")
            return meta[key]

        def parse(key):
            try:
                return json.loads(get(key))
            except json.JSONDecodeError as e:
                raise ValueError(f"policy file {origin}: metadata `{key}` is not valid JSON ({e})") from None

        if get("format") != FORMAT_NAME:
            raise ValueError(
                f"policy file {origin}: metadata `format` is {get('format')!r}, expected {FORMAT_NAME!r}"
            )
        version = get("format_version")
        if version not in READ_VERSIONS:
            raise ValueError(
                f"policy file {origin}: metadata `format_version` is {version!r}, "
                f"this module reads {' and '.join(READ_VERSIONS)}"
            )
        _verify_checksums(tensors, meta, version, origin)
        arch = parse("arch")
        if not isinstance(arch, dict):
            raise ValueError(f"policy file {origin}: metadata `arch` is not a JSON object")
        unknown = sorted(set(arch) - _ARCH_KEYS)
        if unknown:
            raise ValueError(f"policy file {origin}: metadata `arch` has unknown keys {unknown}")
        missing = sorted(_ARCH_KEYS - {"features", "observation"} - set(arch))
        if missing:
            raise ValueError(f"policy file {origin}: metadata `arch` lacks {missing}")
        arch.setdefault("features", "raw")
        fields = arch.setdefault("observation", list(PAPER_FIELDS))
        if fields == "paper":
            fields = arch["observation"] = list(PAPER_FIELDS)
        if (
            not isinstance(fields, list)
            or any(f not in FIELDS for f in fields)
            or len(set(fields)) != len(fields)
            or any(f not in fields for f in _REQUIRED)
        ):
            raise ValueError(
                f"policy file {origin}: metadata `arch.observation` is {fields!r}: a list of distinct fields among "
                f"{sorted(FIELDS)} holding {list(_REQUIRED)}"
            )
        mode = arch["features"]
        if mode not in FEATURE_MODES:
            raise ValueError(
                f"policy file {origin}: unknown feature mode {mode!r} in metadata `arch.features` "
                f"(this module knows {sorted(FEATURE_MODES)})"
            )
        hidden = arch["hidden"]
        if (
            not isinstance(hidden, list)
            or not hidden
            or any(not isinstance(w, int) or w <= 0 for w in hidden)
            or not isinstance(arch["obs_dim"], int)
            or arch["obs_dim"] <= 0
            or not isinstance(arch["action_dim"], int)
            or arch["action_dim"] <= 0
        ):
            raise ValueError(
                f"policy file {origin}: metadata `arch` has obs_dim {arch['obs_dim']!r}, action_dim "
                f"{arch['action_dim']!r}, hidden {hidden!r}: all must be positive and hidden non-empty"
            )
        if not (0 < arch["bn_eps"]) or not (arch["log_std_min"] < arch["log_std_max"]):
            raise ValueError(
                f"policy file {origin}: metadata `arch` has bn_eps {arch['bn_eps']} (must be > 0) and log_std "
                f"[{arch['log_std_min']}, {arch['log_std_max']}] (min must be < max)"
            )
        if arch["obs_dim"] != _feature_dim(mode, fields):
            raise ValueError(
                f"policy file {origin}: metadata `arch.obs_dim` is {arch['obs_dim']}, the {mode} features of "
                f"the observation {fields} have {_feature_dim(mode, fields)} values"
            )
        observation = parse("observation")
        actions = parse("action")
        names = [n for f in fields for n in FIELDS[f]]
        if observation != names:
            raise ValueError(
                f"policy file {origin}: metadata `observation` is {observation}, the layout {fields} names {names}"
            )
        if (
            not isinstance(actions, list)
            or len(actions) != arch["action_dim"]
            or any(not isinstance(a, dict) or not {"name", "scale", "unit"} <= set(a) for a in actions)
        ):
            raise ValueError(
                f"policy file {origin}: metadata `action` must list action_dim {arch['action_dim']} "
                f"{{name, scale, unit}} objects"
            )

        specs, layout_hash = _layout(arch)
        if get("layout_hash") != layout_hash:
            raise ValueError(
                f"policy file {origin}: metadata `layout_hash` is {get('layout_hash')!r}, the architecture in "
                f"`arch` gives {layout_hash!r}"
            )
        params = {}
        for name, shape in specs:
            if name not in tensors:
                raise ValueError(f"policy file {origin}: tensor `{name}` is missing")
            dtype, got_shape, raw = tensors[name]
            if dtype != "F32":
                raise ValueError(f"policy file {origin}: tensor `{name}` has dtype {dtype}, expected F32")
            if got_shape != shape:
                raise ValueError(f"policy file {origin}: tensor `{name}` has shape {got_shape}, expected {shape}")
            if len(raw) != 4 * int(np.prod(shape)):
                raise ValueError(
                    f"policy file {origin}: tensor `{name}` holds {len(raw)} bytes, shape {shape} needs "
                    f"{4 * int(np.prod(shape))}"
                )
            value = np.frombuffer(raw, dtype="<f4").astype(np.float32).reshape(shape)
            if not np.all(np.isfinite(value)):
                bad = value.reshape(-1)[~np.isfinite(value.reshape(-1))][0]
                raise ValueError(f"policy file {origin}: tensor `{name}` holds a non-finite value {bad}")
            flat = value.reshape(-1)
            if np.any(np.abs(flat) > MAX_ABS_VALUE):
                i = int(np.argmax(np.abs(flat) > MAX_ABS_VALUE))
                raise ValueError(
                    f"policy file {origin}: tensor `{name}` holds {flat[i]} at index {i}: above 1e6 in magnitude, "
                    "a damaged or diverged policy"
                )
            if name.endswith(".var") and np.any(flat <= 0):
                i = int(np.argmax(flat <= 0))
                raise ValueError(
                    f"policy file {origin}: tensor `{name}` holds {flat[i]} at index {i}: not a positive running "
                    "variance"
                )
            params[name] = value
        unexpected = sorted(set(tensors) - set(params))
        if unexpected:
            raise ValueError(f"policy file {origin}: holds tensors the layout does not have: {unexpected}")
        return cls(arch, params, observation, actions, origin)

    def _rows(self, obs):
        """obs as a float32 [rows, input_len] array, and whether it was one observation."""
        x = np.asarray(obs, dtype=np.float32)
        single = x.ndim == 1
        if single:
            x = x[None, :]
        if x.ndim != 2:
            raise ValueError(f"observation must be 1-D (one) or 2-D (a batch), got shape {x.shape}")
        if x.shape[1] != self.input_len:
            raise ValueError(
                f"observation has {x.shape[1]} values, the policy takes {self.input_len} "
                f"({', '.join(self.observation_names)})"
            )
        bad = np.argwhere(~np.isfinite(x))
        if bad.size:
            r, i = bad[0]
            raise ValueError(
                f"observation value {x[r, i]} at row {r} index {i} ({self.observation_names[i]}) is not finite"
            )
        return x, single

    def features(self, obs):
        """The network's input for an observation (1-D) or a batch (2-D): the feature transform of the file."""
        x, single = self._rows(obs)
        f = self._transform(x, self.fields)
        return f[0] if single else f

    def _normalise(self, k, x):
        p = self.params
        mul = p[f"bn{k}.scale"] / np.sqrt(p[f"bn{k}.var"] + self._eps)
        return (x - p[f"bn{k}.mean"]) * mul + p[f"bn{k}.bias"]

    @staticmethod
    def _dense(x, w, b, exact):
        if not exact:
            return (x.astype(np.float64) @ w.astype(np.float64) + b).astype(np.float32)
        out = np.repeat(b[None, :], x.shape[0], axis=0)
        for i in range(w.shape[0]):
            out += x[:, i : i + 1] * w[i]
        return out

    def forward(self, obs, exact=True):
        """The head's output: (mean, log_std clipped to [log_std_min, log_std_max]), each [rows, action_dim]
        (or [action_dim] for one observation)."""
        x, single = self._rows(obs)
        x = self._transform(x, self.fields)
        p, bn = self.params, self.arch["batch_norm"]
        if bn:
            x = self._normalise(0, x)
        for k in range(1, len(self.arch["hidden"]) + 1):
            x = np.maximum(self._dense(x, p[f"fc{k}.weight"], p[f"fc{k}.bias"], exact), np.float32(0))
            if bn:
                x = self._normalise(k, x)
        out = self._dense(x, p["head.weight"], p["head.bias"], exact)
        k = self.action_dim
        mean, log_std = out[:, :k], np.clip(out[:, k:], *self._log_std)
        return (mean[0], log_std[0]) if single else (mean, log_std)

    def act(self, obs, deterministic=True, rng=None, noise=None, exact=True):
        """The action in [-1, 1]^action_dim (float32) for one observation (1-D) or a batch (2-D): tanh(mean)
        when deterministic, else tanh(mean + exp(log_std) * eps) with eps standard normal, drawn from `rng` (a
        numpy Generator; a fresh one if None) unless given as `noise` (shaped like the actions)."""
        x, single = self._rows(obs)
        mean, log_std = self.forward(x, exact=exact)
        if deterministic:
            a = _tanh(mean)
            return a[0] if single else a
        if noise is None:
            rng = np.random.default_rng() if rng is None else rng
            noise = rng.standard_normal(mean.shape).astype(np.float32)
        else:
            noise = np.asarray(noise, dtype=np.float32).reshape(mean.shape)
        a = _tanh(mean + _exp(log_std) * noise)
        return a[0] if single else a

    def command(self, action):
        """The targets an action asks for (action * scale: omega_c in rad/s, phi_c in rad), in float64."""
        return np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0) * self.action_scale


def main(argv=None):
    import argparse

    parser = argparse.ArgumentParser(description="Print the action of a maneuvernet policy file for one observation.")
    parser.add_argument("policy", help="policy.safetensors")
    parser.add_argument("obs", nargs="+", type=float, help="the observation's values, in the policy's order")
    parser.add_argument("--stochastic", action="store_true", help="sample instead of tanh(mean)")
    parser.add_argument("--seed", type=int, default=None, help="seed of the stochastic sample")
    parser.add_argument("--command", action="store_true", help="also print action * scale (omega_c, phi_c)")
    # Observations may start with '-' ("-1e-05"): everything but the options is positional.
    argv = list(sys.argv[1:] if argv is None else argv)
    flags, values = [], []
    while argv:
        a = argv.pop(0)
        if a in ("--stochastic", "--command", "-h", "--help") or a.startswith("--seed="):
            flags.append(a)
        elif a == "--seed":
            flags += [a, argv.pop(0) if argv else ""]
        else:
            values.append(a)
    args = parser.parse_args(flags + ["--"] + values)
    try:
        policy = Policy.load(args.policy)
        action = policy.act(
            np.array(args.obs), deterministic=not args.stochastic, rng=np.random.default_rng(args.seed)
        )
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(" ".join(repr(float(a)) for a in action))
    if args.command:
        targets = zip(policy.action_names, policy.command(action).tolist(), policy.action_units)
        print(" ".join(f"{n}={v!r} {u}" for n, v, u in targets))
    return 0


if __name__ == "__main__":
    sys.exit(main())
