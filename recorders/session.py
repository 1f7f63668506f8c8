"""The recording session: idle → recording → save | discard → reset, states first, paced at the
task's control rate, never losing a saved episode.

Each control step the session polls its source (:mod:`recorders.sources`), passes the target
through the safety filter (:class:`recorders.safety.SafetyLimits`: step limit, workspace box),
builds the dataset's 10-D absolute action and steps the env without rendering. While recording it
keeps, per step, the observation of the state *before* the action (``agent_pos``,
``object_state``, the flattened MuJoCo state, ``joint_pos``, ``timestamp``) and the action itself
(``action``, ``action_delta``), the DP3 convention of ``fgo_studio.sim.rollout``. The episode
lives in memory until "save" appends it with the store's one atomic commit, so a SIGKILL loses
only the episode in progress and "discard" leaves no trace. Point clouds are rendered from the
states afterwards (``fgo-studio dataset render``).

Everything that touches the env runs on the thread that calls :meth:`RecordingSession.step` /
:meth:`RecordingSession.run`; other threads (a UI) call :meth:`RecordingSession.command`.
"""

from __future__ import annotations

import gc
import os
import queue
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from fgo_studio.data.schema import SIM_STATE_KEY
from fgo_studio.data.store import ReplayStore
from fgo_studio.errors import ConfigError, DatasetError
from fgo_studio.sim.actions import make_abs10
from recorders.safety import SafetyLimits
from recorders.sources.base import Source

ACTION_SPACE = "abs_pos3_rot6d_gripper1"
"""The 10-D absolute action of docs/interfaces.md (as ``fgo_studio.data.generate``)."""
COMMANDS = ("start", "save", "discard", "reset", "rerecord", "success", "stop")


def reset_seed(seed: int, episode: int, attempt: int) -> int:
    """Reset seed of attempt ``attempt`` at episode index ``episode`` (re-record reuses it)."""
    return int(np.random.SeedSequence([int(seed), 7, int(episode), int(attempt)]).generate_state(1)[0])


@dataclass(frozen=True)
class SessionConfig:
    """How a recording session paces, limits and stores."""

    out: str = "data/teleop.zarr"
    """Dataset folder: created, or continued when it exists (same task)."""
    realtime: bool = True
    """Pace steps at the task's control rate (off: as fast as the sim runs, for scripted input)."""
    episodes: int | None = None
    """Stop after this many episodes are saved in this session (None: until stopped)."""
    max_steps: int | None = None
    """Step limit of an episode (default 3 × the task's episode_length); at the limit the episode
    is saved, with its task success as the success flag."""
    auto_start: bool = True
    """Start recording right after each reset (headless); the studio starts on its button."""
    seed: int = 0
    """Base seed of the reset placements."""
    max_step_pos: float = 0.03
    """Safety: largest target motion per control step [m]."""
    max_step_rot: float = 0.25
    """Safety: largest target rotation per control step [rad]."""
    timing_window: int = 2400
    """Control steps kept for the jitter and latency figures (2 minutes at 20 Hz)."""
    rt_priority: int = 10
    """With ``realtime``, run the loop thread under the round-robin real-time policy (SCHED_RR) at
    this priority (1–99) where the OS allows it (root, CAP_SYS_NICE, or an ``rtprio`` limit of at
    least this much), restored when :meth:`RecordingSession.run` returns; 0 or not allowed: the
    normal policy. On a loaded 2-core machine this is what keeps the 20 Hz loop on time (the
    kernel's autogroups make a thread's nice value useless against other terminals' programs):
    docs/notebook/2026-12-18-recorder-under-load.md."""


@dataclass
class EpisodeRecord:
    """What the session remembers about a saved episode (also stored in the ``teleop`` attribute)."""

    index: int
    steps: int
    success: bool
    task_success: bool
    user_mark: bool
    source: str
    seed: int
    duration_s: float


def _restore_policy(policy: int, param) -> None:
    """Give the calling thread back its scheduling policy. Without CAP_SYS_NICE the kernel keeps
    the reset-on-fork flag once set (sched(7)), so it is kept then; never raises."""
    for p in (policy, policy | getattr(os, "SCHED_RESET_ON_FORK", 0)):
        try:
            os.sched_setscheduler(0, p, param)
            return
        except OSError:
            continue


def _no_mark(t: float) -> None:
    """The phase mark when no :class:`PhaseLog` is set."""


@dataclass
class LoopTiming:
    """Rolling loop figures: ``jitter`` = |step start − schedule| [s]; ``latency`` = input → env.step [s]."""

    jitter: deque = field(default_factory=lambda: deque(maxlen=2400))
    latency: deque = field(default_factory=lambda: deque(maxlen=2400))
    latency_sent: deque = field(default_factory=lambda: deque(maxlen=2400))
    step_time: deque = field(default_factory=lambda: deque(maxlen=2400))
    steps: int = 0
    dropped: int = 0
    """Control periods that passed with no step (the loop fell more than one period behind)."""

    def summary(self) -> dict:
        def pct(d, q):
            return float(np.percentile(np.asarray(d), q) * 1e3) if d else None

        return {"steps": self.steps, "dropped": self.dropped,
                "jitter_ms": {"p50": pct(self.jitter, 50), "p99": pct(self.jitter, 99), "max": pct(self.jitter, 100)},
                "latency_ms": {"p50": pct(self.latency, 50), "p99": pct(self.latency, 99)},
                "step_ms": {"p50": pct(self.step_time, 50), "p99": pct(self.step_time, 99)}}


PHASES = ("poll", "handle", "observe", "env_step", "post", "listeners")
"""The parts of one control step, in order (wall time each, :class:`PhaseLog`): ``poll`` the
source and drain the command queue, ``handle`` its events and commands (a save's dataset append
and a reset fall here), ``observe`` the pre-action observation into the episode buffer (recording
only), ``env_step`` the MuJoCo steps of one control period, ``post`` the action bookkeeping (and
the save at the step limit), ``listeners`` the UI callbacks."""


def _runq_ns(fd: int | None) -> int:
    """Run-queue wait so far [ns] of the thread that opened ``fd`` (/proc/thread-self/schedstat,
    second field; its first, the on-CPU time, is updated only at ticks: ``time.thread_time`` is exact)."""
    return 0 if fd is None else int(os.pread(fd, 128, 0).split()[1])


class PhaseLog:
    """Where the time of each control period goes: one row per period (off unless the owner sets
    ``session.phases = PhaseLog()`` before :meth:`RecordingSession.run`; ``fgo-studio bench record``
    does).

    A row (all seconds) holds ``late`` (step start − its schedule), ``slept`` (the sleep asked
    for), ``wake_runq`` (run-queue wait during that sleep and wake: the thread was runnable but the
    OS gave it no core), the wall time of each phase of :data:`PHASES`, ``busy`` (step start →
    end, their sum), ``cpu`` and ``runq`` (the loop thread's on-CPU and run-queue-wait time within
    ``busy``: ``time.thread_time`` and the kernel's per-thread schedstat; ``busy − cpu − runq`` is time blocked: the
    GIL, a lock, I/O) and ``gc`` (collector pauses in any thread of the process overlapping the
    period, from ``gc.callbacks``; a collection holds the GIL). Without /proc (not Linux) the
    schedstat fields are 0.
    """

    def __init__(self) -> None:
        self.rows: list[dict] = []
        self.gc_s = 0.0
        """Collector pause time so far [s] (any thread)."""
        self.gc_runs = 0
        self._gc_t0 = 0.0
        self.marks: list[float] = []
        """Phase end times of the step in progress (monotonic [s]), filled by ``step``."""

    def _gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_t0 = time.perf_counter()
        else:
            self.gc_s += time.perf_counter() - self._gc_t0
            self.gc_runs += 1

    def __enter__(self) -> "PhaseLog":
        gc.callbacks.append(self._gc)
        try:
            self._fd = os.open("/proc/thread-self/schedstat", os.O_RDONLY)  # the loop thread's own
        except OSError:
            self._fd = None
        return self

    def __exit__(self, *exc) -> None:
        if self._gc in gc.callbacks:
            gc.callbacks.remove(self._gc)
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def sample(self) -> tuple[int, int, float]:
        """``(thread CPU ns, run-queue wait ns, GC pause s)`` now (call on the loop thread)."""
        return time.thread_time_ns(), _runq_ns(self._fd), self.gc_s

    def add(self, late: float, slept: float, t_start: float, s0: tuple, s1: tuple, s2: tuple) -> None:
        """One period: sleep began at sample ``s0``, the step started at ``t_start`` (sample ``s1``)
        and ended now (``s2``); ``marks`` holds the phase ends (missing ones: the step returned early)."""
        m = self.marks
        t_end = m[-1] if len(m) == len(PHASES) else time.monotonic()
        m = m + [t_end] * (len(PHASES) - len(m))
        row = {"late": late, "slept": slept, "wake_runq": (s1[1] - s0[1]) * 1e-9}
        prev = t_start
        for name, t in zip(PHASES, m):
            row[name] = t - prev
            prev = t
        row.update(busy=t_end - t_start, cpu=(s2[0] - s1[0]) * 1e-9, runq=(s2[1] - s1[1]) * 1e-9, gc=s2[2] - s0[2])
        self.rows.append(row)
        self.marks = []


class RecordingSession:
    """Records episodes from ``source`` in ``env`` into the dataset at ``config.out``.

    Args:
        env: a :class:`~fgo_studio.sim.env.SimEnv` built for the dataset (``make_dataset_env``).
        source: an input :class:`~recorders.sources.base.Source` (started by the caller or here).
        config: :class:`SessionConfig`.
        log: called with one line per user-facing event (saved, discarded, ...).
    """

    def __init__(self, env, source: Source, config: SessionConfig = SessionConfig(), log: Callable[[str], None] | None = None) -> None:
        if getattr(env.spec, "action_space", ACTION_SPACE) != ACTION_SPACE:
            raise ConfigError(f"recording by hand is off for task {env.spec.name!r}: its {env.spec.action_space!r} actions (the hand's "
                              f"joint targets) have no gizmo mapping; record it with `fgo-studio generate` (docs/tasks.md)")
        self.env = env
        self.source = source
        self.config = config
        self.spec = env.spec
        self.log = log or (lambda line: None)
        self.limits = SafetyLimits.for_task(self.spec, config.max_step_pos, config.max_step_rot)
        self.max_steps = config.max_steps or 3 * self.spec.episode_length
        self.store = self._open_store(config.out)
        self.state = "idle"
        self.saved: list[EpisodeRecord] = []
        self.discarded = 0
        self.stopped = False
        self.timing = LoopTiming(*(deque(maxlen=config.timing_window) for _ in range(4)))
        self.limited_steps = 0
        self._commands: queue.Queue[str] = queue.Queue()
        self._buf: dict[str, list] = {}
        self._user_mark = False
        self._task_success = False
        self._attempt = 0
        self._seed = 0
        self._t0 = 0.0
        self._target_pos = np.zeros(3)
        self._target_R = np.eye(3)
        self._gripper = -1.0
        self.listeners: list[Callable[["RecordingSession"], None]] = []
        """Called after every step on the session's thread (keep them fast: the studio only
        copies what it shows)."""
        self.lock = threading.Lock()
        self._last_index = -1
        self.resets = 0
        """Scene resets so far (a viewer moves its gizmo to the new pose when this changes)."""
        self.loop_priority = "normal"
        """The loop thread's scheduling while :meth:`run` runs (``SCHED_RR 10``, or ``normal ...``)."""
        self.phases: PhaseLog | None = None
        """Set to a :class:`PhaseLog` before :meth:`run` to time every period's phases."""
        self.reset_scene(new_episode=True)

    # --- the dataset -----------------------------------------------------------------------------
    def _open_store(self, out: str) -> ReplayStore:
        from fgo_studio.data.sim_env import MODEL_SEED

        out = os.fspath(out)
        if os.path.exists(out):
            store = ReplayStore.open(out, mode="a")
            task = store.attrs.get("task")
            if task != self.spec.name:
                store.close()
                raise DatasetError(f"{out!r} holds task {task!r}; cannot record task {self.spec.name!r} into it; choose another --out")
            if abs(float(store.attrs.get("control_rate", 0)) - float(self.spec.control_freq)) > 1e-9:
                store.close()
                raise DatasetError(f"{out!r} was recorded at {store.attrs.get('control_rate')} Hz, this task runs at {self.spec.control_freq} Hz")
            if store.attrs.get("action_space") != ACTION_SPACE:
                store.close()
                raise DatasetError(f"{out!r} has action space {store.attrs.get('action_space')!r}, expected {ACTION_SPACE!r}")
            return store
        return ReplayStore.create(out, {
            "task": self.spec.name, "control_rate": float(self.spec.control_freq), "action_space": ACTION_SPACE,
            "source": "scripted" if self.source.name == "scripted" else "teleop", "noise": {"kind": "none"},
            "model_seed": MODEL_SEED, "episode_length": self.spec.episode_length,
            "teleop": {"episodes": []},
        })

    # --- commands from other threads ---------------------------------------------------------------
    def command(self, name: str) -> None:
        """Queue ``start | save | discard | reset | rerecord | success | stop`` (thread-safe)."""
        if name not in COMMANDS:
            raise ConfigError(f"unknown session command {name!r}; expected one of {COMMANDS}")
        self._commands.put(name)

    # --- state machine ---------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        return self.state == "recording"

    @property
    def episode_steps(self) -> int:
        return len(self._buf.get("action", ()))

    @property
    def target(self) -> tuple[np.ndarray, np.ndarray, float]:
        """The target commanded last: ``(pos (3,), R (3, 3), gripper)``."""
        return self._target_pos.copy(), self._target_R.copy(), self._gripper

    def reset_scene(self, new_episode: bool = True, seed: int | None = None) -> None:
        """Reset the env (a fresh placement, or the same one to re-record) and drop unsaved steps.

        ``seed``: reset to this placement (re-recording a saved episode reuses its seed).
        """
        if new_episode:  # another placement at the same index after a discard; re-record keeps it
            n = self.store.n_episodes
            self._attempt = self._attempt + 1 if n == self._last_index else 0
            self._last_index = n
        self._seed = reset_seed(self.config.seed, self.store.n_episodes, self._attempt) if seed is None else int(seed)
        self.env.reset(seed=self._seed)
        self._target_pos, self._target_R = self.env.eef_pose()
        self._gripper = -1.0
        self.source.reset(self.env, self._target_pos.copy(), self._target_R.copy())
        self._buf = {}
        self._user_mark = self._task_success = False
        self.state = "idle"
        self.resets += 1
        if self.config.auto_start:
            self.start()

    def start(self) -> None:
        if self.state == "recording":
            return
        self.state = "recording"
        self._buf = {k: [] for k in ("action", "action_delta", "agent_pos", "object_state", SIM_STATE_KEY, "joint_pos", "timestamp")}
        self._t0 = time.monotonic()

    def discard(self) -> None:
        n = self.episode_steps
        if self.state == "recording":
            self.discarded += 1
            self.log(f"discarded the episode ({n} steps)")
        self.reset_scene(new_episode=True)

    def save(self) -> EpisodeRecord | None:
        """Append the episode in progress (atomic) and reset; None when there is nothing to save."""
        if self.state != "recording" or self.episode_steps == 0:
            self.log("nothing to save: no episode is being recorded")
            return None
        ep = {k: np.asarray(v, dtype=np.float64 if k in (SIM_STATE_KEY, "joint_pos", "timestamp") else np.float32)
              for k, v in self._buf.items()}
        if self.store.n_episodes:  # continuing a dataset: store the keys it has (rendered ones come later)
            have = set(self.store.keys()) | set(self.store.partial_keys())
            ep = {k: v for k, v in ep.items() if k in have}
        rec = EpisodeRecord(self.store.n_episodes, self.episode_steps, bool(self._task_success or self._user_mark),
                            bool(self._task_success), bool(self._user_mark), self.source.name, int(self._seed),
                            float(time.monotonic() - self._t0))
        teleop = dict(self.store.attrs.get("teleop", {"episodes": []}))
        teleop["episodes"] = [*teleop.get("episodes", []), rec.__dict__]
        self.store.append_episode(ep, attrs_update={"teleop": teleop})
        self.saved.append(rec)
        self.log(f"saved episode {rec.index} ({rec.steps} steps, success={rec.success}, source={rec.source})")
        self.reset_scene(new_episode=True)
        return rec

    def rerecord(self) -> EpisodeRecord | None:
        """Re-record: restart the episode in progress from its placement or, when none has a step
        yet, remove the episode this session saved last (one atomic commit) and record it again
        from the same placement. Returns the removed episode's record, or None.

        Only episodes saved in this session are removed; older ones of a continued dataset are
        never touched.
        """
        last = self.saved[-1] if self.saved else None
        if self.episode_steps == 0 and last is not None and last.index == self.store.n_episodes - 1:
            teleop = dict(self.store.attrs.get("teleop", {"episodes": []}))
            teleop["episodes"] = [e for e in teleop.get("episodes", []) if e.get("index") != last.index]
            self.store.drop_last_episode(attrs_update={"teleop": teleop})
            self.saved.pop()
            self.log(f"removed saved episode {last.index} ({last.steps} steps); re-recording it from the same placement")
            self._last_index = last.index
            self.reset_scene(new_episode=False, seed=last.seed)
            return last
        if self.state == "recording" and self.episode_steps:
            self.discarded += 1
            self.log(f"re-recording the episode ({self.episode_steps} steps dropped)")
        self.reset_scene(new_episode=False)
        return None

    def _handle(self, name: str) -> bool:
        """Apply one event or command; returns True when the scene was reset."""
        if name == "start":
            self.start()
        elif name == "success":
            self._user_mark = True
        elif name == "save":
            return self.save() is not None
        elif name in ("discard", "reset"):
            self.discard()
            return True
        elif name == "rerecord":
            self.rerecord()
            return True
        elif name == "stop":
            self.stopped = True
        return False

    # --- one control step --------------------------------------------------------------------------
    def step(self, now: float | None = None) -> bool:
        """Poll the source, handle its events, and step the env once; False once stopped."""
        now = time.monotonic() if now is None else now
        if self.stopped:
            return False
        mark = self.phases.marks.append if self.phases is not None else _no_mark
        with self.lock:
            cmd = self.source.poll(self.env, now, self._target_pos.copy(), self._target_R.copy())
            names = list(cmd.events)
            while True:
                try:
                    names.append(self._commands.get_nowait())
                except queue.Empty:
                    break
            mark(time.monotonic())
            was_reset = False
            for name in names:
                was_reset = self._handle(name) or was_reset
                if self.stopped:
                    return False
            if self.config.episodes is not None and len(self.saved) >= self.config.episodes:
                self.stopped = True
                return False
            mark(time.monotonic())
            if was_reset:  # the command was meant for the old scene
                return True
            if cmd.engaged and cmd.pos is not None:
                want_pos, want_R = cmd.pos, (cmd.R if cmd.R is not None else self._target_R)
            else:
                want_pos, want_R = self._target_pos, self._target_R
            pos, R, limited = self.limits.apply(self._target_pos, self._target_R, want_pos, want_R)
            self.limited_steps += int(limited)
            g = float(np.clip(cmd.gripper, -1.0, 1.0)) if np.isfinite(cmd.gripper) else self._gripper
            action = make_abs10(pos, R, g)
            rec = self.state == "recording"
            if rec:
                pipe = self.env.pipeline
                self.env.raw.sim.forward()
                b = self._buf
                b["agent_pos"].append(pipe.agent_pos())
                b["object_state"].append(pipe.object_state())
                b[SIM_STATE_KEY].append(self.env.get_state())
                b["joint_pos"].append(pipe.joint_positions())
                b["timestamp"].append(time.monotonic() - self._t0)
            t_apply = time.monotonic()
            mark(t_apply)
            if cmd.t_input is not None:
                self.timing.latency.append(t_apply - cmd.t_input)
            if cmd.t_sent is not None:
                self.timing.latency_sent.append(t_apply - cmd.t_sent)
            _, info = self.env.step(action, observe=False)
            t_stepped = time.monotonic()
            mark(t_stepped)
            self.timing.step_time.append(t_stepped - t_apply)
            self._target_pos, self._target_R, self._gripper = pos, R, g
            if rec:
                self._buf["action"].append(action)
                self._buf["action_delta"].append(info["action_delta"])
                self._task_success = self._task_success or bool(info["success"])
                if self.episode_steps >= self.max_steps:
                    self.log(f"episode reached the step limit ({self.max_steps}); saving it")
                    self.save()
            self.timing.steps += 1
            mark(time.monotonic())
        for fn in self.listeners:
            fn(self)
        mark(time.monotonic())
        return not self.stopped

    def run(self, stop: threading.Event | None = None) -> None:
        """Step until stopped (an event, ``config.episodes`` saved, or ``stop`` set), paced in real time.

        Paced, the calling thread runs under SCHED_RR at ``config.rt_priority`` where allowed
        (``self.loop_priority`` says what it got) and gets its old policy back on return.
        """
        restore = self._raise_priority() if self.config.realtime else None
        try:
            if self.phases is not None:
                with self.phases:  # opened on this thread: its schedstat is the loop thread's
                    self._run(stop, self.phases)
            else:
                self._run(stop, None)
        finally:
            if restore is not None:
                _restore_policy(*restore)

    def _raise_priority(self) -> tuple | None:
        """Put the calling thread under SCHED_RR; returns its old ``(policy, param)`` or None."""
        prio = int(self.config.rt_priority)
        if prio <= 0 or not hasattr(os, "SCHED_RR"):
            self.loop_priority = "normal"
            return None
        try:
            old = (os.sched_getscheduler(0), os.sched_getparam(0))  # 0: the calling thread (Linux)
            # RESET_ON_FORK: a process started from this thread (a listener's job) runs normally
            os.sched_setscheduler(0, os.SCHED_RR | getattr(os, "SCHED_RESET_ON_FORK", 0),
                                  os.sched_param(min(prio, os.sched_get_priority_max(os.SCHED_RR))))
        except OSError as e:
            self.loop_priority = f"normal (SCHED_RR not allowed: {e.strerror or e})"
            self.log("real-time priority not allowed (run as root, or give your user an rtprio limit of "
                     f"{prio} or more); the loop may miss periods on a busy CPU")
            return None
        self.loop_priority = f"SCHED_RR {prio}"
        return old

    def _run(self, stop: threading.Event | None, phases: PhaseLog | None) -> None:
        dt = self.spec.dt
        deadline = time.monotonic()
        while not (stop is not None and stop.is_set()):
            s0 = phases.sample() if phases is not None else None
            now = time.monotonic()
            slept = late = 0.0
            if self.config.realtime:
                if now < deadline:
                    slept = deadline - now
                    time.sleep(slept)
                    now = time.monotonic()
                late = now - deadline
                self.timing.jitter.append(abs(late))
                if late > dt:  # fell behind by whole periods: count them, do not try to catch up
                    missed = int(late // dt)
                    self.timing.dropped += missed
                    deadline += missed * dt
                deadline += dt
            if phases is None:
                if not self.step(now):
                    break
                continue
            s1 = phases.sample()
            go_on = self.step(now)
            phases.add(late, slept, now, s0, s1, phases.sample())
            if not go_on:
                break

    def close(self) -> None:
        """Close the dataset (an unsaved episode is dropped)."""
        if self.state == "recording" and self.episode_steps:
            self.log(f"the unsaved episode ({self.episode_steps} steps) was not saved")
        self.store.close()

    def status(self) -> dict:
        """JSON-ready summary for the user: state, counts, timing, the source's own status."""
        return {"state": self.state, "episode_steps": self.episode_steps, "saved": len(self.saved),
                "dataset_episodes": self.store.n_episodes, "discarded": self.discarded,
                "limited_steps": self.limited_steps, "loop_priority": self.loop_priority, "timing": self.timing.summary(), "source": self.source.status()}
