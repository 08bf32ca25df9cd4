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
    def __init__(self, seed, half=2.0, max_steps=800, d_th=0.15):
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (14,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.rng = np.random.default_rng(seed)
        self.half, self.max_steps, self.d_th = half, max_steps, d_th

    def _obs(self):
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

if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--steps", type=int, default=50000)
    p.add_argument("--critic-width", type=int, default=256)
    p.add_argument("--half", type=float, default=2.0)
    p.add_argument("--max-steps", type=int, default=800)
    p.add_argument("--learning-starts", type=int, default=1000)
    args = p.parse_args()
    from sbx import CrossQ
    from stable_baselines3.common.callbacks import BaseCallback
    env = Task(9527, args.half, args.max_steps)

    class Log(BaseCallback):
        def __init__(self):
            super().__init__(); self.eps = []; self.t0 = time.time()
        def _on_step(self):
            for info, done in zip(self.locals["infos"], self.locals["dones"]):
                if done:
                    self.eps.append(info.get("is_success", False))
                    if len(self.eps) % 10 == 0:
                        w = self.eps[-100:]
                        print(f"step {self.num_timesteps} episodes {len(self.eps)} success_100 {np.mean(w):.2f} "
                              f"wall {time.time()-self.t0:.0f}s", flush=True)
            return True

    model = CrossQ("MlpPolicy", env, seed=9527, learning_starts=args.learning_starts, verbose=0,
                   policy_kwargs=dict(net_arch=dict(pi=[256, 256], qf=[args.critic_width, args.critic_width])))
    model.learn(args.steps, callback=Log())
