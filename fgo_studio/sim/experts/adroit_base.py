"""What the Adroit experts share: joint-target commands, palm inverse kinematics, phases.

An Adroit expert keeps a commanded joint-target vector ``q_cmd`` (one entry per actuated joint,
the simulator's joint positions [rad] or [m]) and turns it into the action ``(A,)`` with
:meth:`~fgo_studio.sim.envs.adroit.AdroitEnv.action_of_qpos`. The arm moves the palm site
``S_grasp`` by damped least squares on the site Jacobian (``mujoco.mj_jacSite``) over chosen arm
joints, as an integral controller on the commanded targets (the position actuators sag under
gravity, the integral takes that out). Fingers move by interpolating between postures. Object
poses come from the simulator (privileged state), as for any scripted demonstrator.
"""

from __future__ import annotations

import numpy as np


class AdroitExpert:
    """A phase machine over joint targets; subclasses define :meth:`plan` (a list of phase names)
    and :meth:`phase` (one step of the named phase, returning True when it is over)."""

    task: str = ""

    def __init__(self, ik_integral: float = 0.08, ik_max_fix: float = 0.06, ik_damping: float = 1e-3, max_step: float = 0.03,
                 carrot_step: float = 0.008, arm_damping: float = 0.15, overdrive: float = 0.0) -> None:
        self.arm_damping = float(arm_damping)
        """Velocity feedback [s] on the arm's joint targets (extra damping = 200 · this, N·s/m)."""
        self.overdrive = float(overdrive)
        """Extra proportional gain on the arm: the command leads the target by ``overdrive`` × the
        joint's error (0: the servos' own stiffness 200 alone, a 0.1 m step settles in about 0.4 s)."""
        self.carrot_step = float(carrot_step)
        """Largest move of the palm's IK target per step [m] (0.4 m/s at 50 Hz)."""
        self.ik_integral = float(ik_integral)
        self.ik_max_fix = float(ik_max_fix)
        self.ik_damping = float(ik_damping)
        self.max_step = float(max_step)
        """Largest change of one arm joint target per step [rad or m]."""
        self._plan: list[str] = []
        self.i = 0

    # --- interface ---------------------------------------------------------------------------
    def reset(self, env, rng: np.random.Generator | None = None) -> None:
        self.rng = rng if rng is not None else np.random.default_rng(0)
        m = env.sim.model
        self.q_cmd = np.array(env.raw.data.qpos[env._act_qpos], dtype=np.float64)
        self._joint_of = {m.joint(int(j)).name: k for k, j in enumerate(m.actuator_trnid[:, 0])}
        self._range = np.array(m.jnt_range[m.actuator_trnid[:, 0]], dtype=np.float64)
        self._arm = np.array([k for j, k in self._joint_of.items() if j.startswith("AR")], dtype=int)
        self.memo: dict[str, object] = {}
        self._plan = self.plan()
        self.i = 0
        self.k = 0

    @property
    def done(self) -> bool:
        return self.i >= len(self._plan)

    @property
    def phase_name(self) -> str:
        return self._plan[self.i] if not self.done else "done"

    def act(self, env) -> np.ndarray:
        """The next action ``(A,)`` in [−1, 1]; after the last phase it holds the last targets."""
        if not self.done:
            over = self.phase(self._plan[self.i], env, self.k)
            self.k += 1
            if over:
                self.i += 1
                self.k = 0
        self.q_cmd = np.clip(self.q_cmd, self._range[:, 0], self._range[:, 1])
        q = self.q_cmd.copy()
        # velocity feedback on the arm's servos: the arm's slide and hinges are underdamped
        # (stiffness 200, damping 20: a 0.1 m step overshoots by about a quarter)
        q[self._arm] -= self.arm_damping * env.raw.data.qvel[env._act_dof[self._arm]]
        if self.overdrive:
            q[self._arm] += self.overdrive * (self.q_cmd[self._arm] - env.raw.data.qpos[env._act_qpos[self._arm]])
        return env.action_of_qpos(self._qpos_of(env, q))

    # --- helpers -------------------------------------------------------------------------------
    def plan(self) -> list[str]:  # pragma: no cover - abstract
        raise NotImplementedError

    def phase(self, name: str, env, k: int) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    followers: dict[str, tuple[str, float]] = {}
    """``{follower: (leader, factor)}``: joint targets set to ``factor`` × a leader's (e.g. the
    wrist undoing the arm's pitch so the hand stays level); the IK Jacobian includes them."""

    def couple(self) -> None:
        for f, (lead, c) in self.followers.items():
            self.q_cmd[self._joint_of[f]] = c * self.q_cmd[self._joint_of[lead]]

    def _qpos_of(self, env, q_cmd: np.ndarray) -> np.ndarray:
        q = np.array(env.raw.data.qpos, dtype=np.float64)
        q[env._act_qpos] = q_cmd
        return q

    def idx(self, *joints: str) -> np.ndarray:
        """Indices into ``q_cmd`` of the named joints."""
        return np.array([self._joint_of[j] for j in joints])

    def set_joints(self, joints: dict[str, float]) -> None:
        for j, v in joints.items():
            self.q_cmd[self._joint_of[j]] = v

    def move_joints(self, joints: dict[str, float], rate: float) -> bool:
        """Move the named joint targets toward the values by at most ``rate`` per step; True when there."""
        there = True
        for j, v in joints.items():
            k = self._joint_of[j]
            d = float(v) - self.q_cmd[k]
            if abs(d) > rate:
                there = False
                d = rate * np.sign(d)
            self.q_cmd[k] += d
        return there

    def palm_ik(self, env, target: np.ndarray, joints: tuple[str, ...], site: int | None = None, iters: int = 3) -> float:
        """Move ``site`` (default the palm) of the *commanded* configuration toward ``target`` (3,) [m]
        by damped least squares over the named joints' targets (kinematics on a scratch ``MjData``,
        each joint at most ``max_step`` per step); returns the real site's distance to ``target`` [m]."""
        import mujoco

        m, d = env.raw.model, env.raw.data
        site = env.palm_site if site is None else site
        if "scratch" not in self.memo:
            self.memo["scratch"] = mujoco.MjData(m)
        s = self.memo["scratch"]
        k = self.idx(*joints)
        dofs = [int(m.jnt_dofadr[m.actuator_trnid[i, 0]]) for i in k]
        goal = np.asarray(target, np.float64)
        carrot = self.memo.get("carrot")
        carrot = np.array(d.site_xpos[site]) if carrot is None else carrot
        step = goal - carrot
        n = float(np.linalg.norm(step))
        carrot = goal.copy() if n <= self.carrot_step else carrot + step * (self.carrot_step / n)
        self.memo["carrot"] = carrot
        # integral of the real site's error: takes out the servos' sag under gravity and contact
        fix = self.memo.get("ik_fix", np.zeros(3)) + self.ik_integral * (carrot - d.site_xpos[site])
        n = float(np.linalg.norm(fix))
        fix = fix * (self.ik_max_fix / n) if n > self.ik_max_fix else fix
        self.memo["ik_fix"] = fix
        target = carrot + fix
        start = self.q_cmd[k].copy()
        jacp = np.zeros((3, m.nv))
        for _ in range(iters):
            self.couple()
            s.qpos[:] = self._qpos_of(env, self.q_cmd)
            mujoco.mj_kinematics(m, s)
            mujoco.mj_comPos(m, s)
            mujoco.mj_jacSite(m, s, jacp, None, site)
            J = jacp[:, dofs].copy()
            for f, (lead, c) in self.followers.items():
                if lead in joints:
                    J[:, joints.index(lead)] += c * jacp[:, int(m.jnt_dofadr[m.actuator_trnid[self._joint_of[f], 0]])]
            err = target - s.site_xpos[site]
            dq = J.T @ np.linalg.solve(J @ J.T + self.ik_damping * np.eye(3), err)
            self.q_cmd[k] = np.clip(self.q_cmd[k] + dq, self._range[k, 0], self._range[k, 1])
        self.q_cmd[k] = start + np.clip(self.q_cmd[k] - start, -self.max_step, self.max_step)
        self.couple()
        return float(np.linalg.norm(goal - d.site_xpos[site]))
