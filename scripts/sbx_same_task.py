"""SBX CrossQ (the library the paper trained with) on a Python port of maneuvernet's kinematic task, to compare
learning per env step with `learner-proc train --in-process` on the same task.

The port follows shared/src/robot.rs and shared/src/env.rs: the 14-value observation, clip / scale / rate limit,
the double-Ackermann mapping, the exact-arc kinematic step, yaw wrapped to (-pi, pi], goals uniform in the
square without those closer than d_th, success, truncation at the step limit or outside the 4 m walls, and the
HS reward (c = 2). Only the goal sequence differs (numpy's generator, not ChaCha8).

Set up once (any folder outside the repo), as for the throughput anchor:
    python3 -m venv .venv && .venv/bin/pip install "sbx-rl==0.20.0" "jax[cpu]==0.5.3" "flax==0.10.3" \
        "optax==0.2.4" "gymnasium==1.1.1" "stable-baselines3==2.6.0" "numpy<2" "tensorflow-probability==0.25.0"
Run:
    .venv/bin/python scripts/sbx_same_task.py --steps 40000 --critic-width 256
Prints `step <n> episodes <k> success_100 <rate>` every 10 episodes, as the project's training log does.

Beside `scripts/time_to_policy.sh` (the same budget of training wall time, the same success test):
    .venv/bin/python scripts/sbx_same_task.py --wall-seconds 480 --egocentric --d-th 0.10 --snapshot-every 10000
trains until 480 s of training have passed (or --steps), keeps the policy every --snapshot-every env steps with the
training time it was taken at, then evaluates each kept policy and the last one deterministically as setting (i)
does: a goal per episode from the origin, 300 steps per episode, goals of seed 9527 (numpy's generator), at
d_th 0.15 and 0.10 m, --eval-steps env steps per radius (default 100 000). --egocentric gives the networks the
project's egocentric input features (shared/src/features.rs: the goal in the robot's frame, its distance, the
pose with cos / sin of the yaw, the robot-frame velocity); --d-th is the training success radius. SBX has no
hindsight relabelling here (its CrossQ takes flat observations), which the project's quick preset uses.
"""
import argparse, math, sys, time
import gymnasium as gym
import numpy as np

R, L, W = 0.21, 0.25, 0.60
MAX_W, MAX_PHI = math.pi, 0.347
DW, DPHI = 2 * math.pi / 40, (math.pi / 6) / 40
DT = 1 / 40

def rate(prev, tgt, step):
    ch = tgt - prev
    return tgt if abs(ch) <= step * (1 + 1e-9) else prev + math.copysign(step, ch)

def ackermann(w, phi):
    s, c = math.sin(abs(phi)), math.cos(abs(phi))
    pi_ = math.atan2(2 * L * s, 2 * L * c - W * s)
    po = math.atan2(2 * L * s, 2 * L * c + W * s)
    ri = math.sqrt((L * c - 0.5 * W * s) ** 2 + (L * s) ** 2) / L
    ro = math.sqrt((L * c + 0.5 * W * s) ** 2 + (L * s) ** 2) / L
    wi, wo = (w, w) if phi == 0 else (w * ri, w * ro)
    if phi >= 0:
        return pi_, po, wi, wo
    return -po, -pi_, wo, wi

def hs(dx, dy, c=2.0):
    return -math.sqrt(dx * dx + (c * (dy + math.copysign(1.0, dy) * max(0.0, abs(dy) - abs(dx)))) ** 2)

class Task(gym.Env):
    def __init__(self, seed, half=2.0, max_steps=800, d_th=0.15, egocentric=False):
        self.egocentric = egocentric
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (16 if egocentric else 14,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.rng = np.random.default_rng(seed)
        self.half, self.max_steps, self.d_th = half, max_steps, d_th

    def _obs(self):
        if self.egocentric:
            cy, sy = math.cos(self.yaw), math.sin(self.yaw)
            gx, gy = self.goal[0] - self.x, self.goal[1] - self.y
            return np.array([cy * gx + sy * gy, -sy * gx + cy * gy, math.hypot(gx, gy), self.x, self.y, cy, sy,
                             self.wl, self.wr, self.pl, self.pr, self.rl, self.rr,
                             cy * self.vx + sy * self.vy, -sy * self.vx + cy * self.vy, self.yr], dtype=np.float32)
        return np.array([self.x, self.y, *self.goal, self.wl, self.wr, self.pl, self.pr, self.rl, self.rr,
                         self.vx, self.vy, self.yaw, self.yr], dtype=np.float32)

    def reset(self, seed=None, options=None):
        self.x = self.y = self.yaw = self.vx = self.vy = self.yr = 0.0
        self.wl = self.wr = self.pl = self.pr = self.rl = self.rr = 0.0
        self.w = self.phi = 0.0
        self.t = 0
        while True:
            g = self.rng.uniform(-self.half, self.half, 2)
            if np.hypot(*g) >= self.d_th:
                break
        self.goal = g
        return self._obs(), {}

    def step(self, a):
        a = np.clip(a, -1, 1)
        self.w = rate(self.w, float(a[0]) * MAX_W, DW)
        self.phi = rate(self.phi, float(a[1]) * MAX_PHI, DPHI)
        pl, pr, wl, wr = ackermann(self.w, self.phi)
        v = R * self.w * math.cos(self.phi)
        yr = R * self.w * math.sin(self.phi) / L
        h = 0.5 * yr * DT
        sinc = 1.0 if abs(h) < 1e-9 else math.sin(h) / h
        ch = self.yaw + h
        self.x += v * DT * sinc * math.cos(ch)
        self.y += v * DT * sinc * math.sin(ch)
        self.yaw = math.remainder(self.yaw + yr * DT, 2 * math.pi)
        self.vx, self.vy, self.yr = v * math.cos(self.yaw), v * math.sin(self.yaw), yr
        self.rl, self.rr = (pl - self.pl) / DT, (pr - self.pr) / DT
        self.pl, self.pr, self.wl, self.wr = pl, pr, wl, wr
        self.t += 1
        gx, gy = self.goal[0] - self.x, self.goal[1] - self.y
        cy, sy = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = cy * gx + sy * gy, -sy * gx + cy * gy
        d = math.hypot(dx, dy)
        success = d < self.d_th
        out = abs(self.x) > 4 or abs(self.y) > 4
        trunc = (not success) and (self.t >= self.max_steps or out)
        return self._obs(), hs(dx, dy), success, trunc, {"is_success": success, "d": d}

def evaluate(model, d_th, steps, egocentric, seed=9527, episode_steps=300):
    """SR of the deterministic policy as setting (i): a new goal of `seed` per episode, from the origin."""
    env = Task(seed, 2.0, episode_steps, d_th, egocentric)
    goals = reached = done_steps = 0
    while done_steps < steps:
        obs, _ = env.reset()
        goals += 1
        while True:
            action, _ = model.predict(obs, deterministic=True)
            obs, _, success, trunc, _ = env.step(action)
            done_steps += 1
            if success or trunc:
                reached += bool(success)
                break
    return reached / goals, goals


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=50000)
    p.add_argument("--critic-width", type=int, default=256)
    p.add_argument("--half", type=float, default=2.0)
    p.add_argument("--max-steps", type=int, default=800)
    p.add_argument("--learning-starts", type=int, default=1000)
    p.add_argument("--d-th", type=float, default=0.15, help="training success radius (m)")
    p.add_argument("--egocentric", action="store_true", help="the project's egocentric input features")
    p.add_argument("--wall-seconds", type=float, default=0.0, help="stop training after this much wall time")
    p.add_argument("--snapshot-every", type=int, default=0, help="keep the policy every N env steps")
    p.add_argument("--eval-steps", type=int, default=100_000, help="env steps per radius of each evaluation")
    args = p.parse_args()
    import os
    import jax
    from sbx import CrossQ
    from stable_baselines3.common.callbacks import BaseCallback
    env = Task(9527, args.half, args.max_steps, args.d_th, args.egocentric)
    print(f"CPU: {next((l.split(':', 1)[1].strip() for l in open('/proc/cpuinfo') if l.startswith('model name')), '?')}"
          f", {os.cpu_count()} cores; jax {jax.__version__} on {jax.devices()[0].platform}", flush=True)

    class Log(BaseCallback):
        def __init__(self):
            super().__init__(); self.eps = []; self.t0 = time.time(); self.kept = []
        def _on_step(self):
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done:
                    self.eps.append(info.get("is_success", False))
                    if len(self.eps) % 10 == 0:
                        w = self.eps[-100:]
                        print(f"step {self.num_timesteps} episodes {len(self.eps)} success_100 {np.mean(w):.2f} "
                              f"wall {time.time()-self.t0:.0f}s", flush=True)
            if args.snapshot_every and self.num_timesteps % args.snapshot_every == 0:
                # The train state is an immutable pytree (weights and BatchRenorm statistics) that each update
                # replaces: keeping the reference keeps the policy of this moment.
                self.kept.append((self.num_timesteps, time.time() - self.t0, self.model.policy.actor_state))
            return not (args.wall_seconds and time.time() - self.t0 >= args.wall_seconds)

    model = CrossQ("MlpPolicy", env, seed=9527, learning_starts=args.learning_starts, verbose=0,
                   policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[args.critic_width, args.critic_width])))
    log = Log()
    model.learn(args.steps, callback=log)
    wall = time.time() - log.t0
    print(f"trained {model.num_timesteps} env steps in {wall:.0f} s", flush=True)
    if args.snapshot_every or args.wall_seconds:
        rows = log.kept + [(model.num_timesteps, wall, model.policy.actor_state)]
        print("| env steps | training time | SR % at 0.15 m | SR % at 0.10 m |")
        print("|---|---|---|---|")
        for steps, seconds, actor_state in rows:
            model.policy.actor_state = actor_state
            cells = []
            for d_th in (0.15, 0.10):
                sr, goals = evaluate(model, d_th, args.eval_steps, args.egocentric)
                cells.append(f"{100 * sr:.1f} ({goals} goals)")
            print(f"| {steps} | {seconds / 60:.1f} min | {cells[0]} | {cells[1]} |", flush=True)
