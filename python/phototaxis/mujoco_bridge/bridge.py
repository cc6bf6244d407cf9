"""mujoco-bridge's loop: the bridge contract of docs/bridges.md, on a `World`.

- Opens node `phototaxis/<robot>/bridge` and the streams `frame` (out), `motor`, `episode`,
  `safety`, `control` (in) and `lifecycle` (out); reports ready, then waits for the
  launcher's start (or, respawned with `--resume`, publishes its predecessor's last frame
  again and goes on from its pose).
- Lockstep: frame n+1 once frame n has its motor command and its verdict; the physics is
  stepped for the command's duration, then the wheels are stopped and the robot settles
  before it is sensed. A frame unanswered for `run.lockstep_resend_ms`, or at a repeated
  start, is published again.
- Real time: a frame every `run.period_ms`; the physics follows the wall clock; a command
  becomes wheel velocity targets from when it is taken until its duration ends or its
  deadline passes, whichever is first.
- The loop is timed as the Rust bridges time it (`timing.py`, `latency.csv`).
- In both: a command past its deadline, for another frame or under a safe stop is never
  driven; a safe stop zeroes the wheel targets at once. Every drive and stop is written to
  `motor-log.csv`. Goal, reset and cap verdicts place the robot at the start (seeded
  noise); a run's last verdict starts the next run in a fresh world seeded for it.
"""

import os
import resource
import sys
import time

import iceoryx2 as iox2
import tomli_w

from .. import payloads as p
from .. import streams
from .timing import LoopTimer

EXIT_OK, EXIT_BAD_CONFIG, EXIT_IPC_FAILURE, EXIT_RUNTIME_FAILURE = 0, 2, 3, 4
ROLE_BRIDGE = 1
FRESH, RESUMED = 0, 1
VERDICT_CONTINUE = 0
#: `SafetyReason::NotRunning`: the watchdog's stop when the run is over or has not begun.
REASON_NOT_RUNNING = 2
EPISODE_RUN_COMPLETE = 1 << 0
CONTROL_START, CONTROL_STOP = 1, 2
SEED_STREAM_WORLD = 1
U64 = (1 << 64) - 1
#: The longest one wait sleeps in lockstep, so that a signal is looked at soon.
SIGNAL_LOOK_S = 0.05
MOTOR_LOG_HEADER = ("event,time_ns,seq,command_stamp_ns,deadline_ns,duration_ms,left_cm_s,"
                    "right_cm_s,flags\n")


def log(message):
    print(f"bridge (mujoco): {message}", file=sys.stderr)


def seed_for_run(seed, run, stream=SEED_STREAM_WORLD):
    """`RunConfig::seed_for_run` (shared-types/src/config/run.rs): SplitMix64 of the run's
    seed and the random source, so that each run of the set is seeded as the other bridges
    seed theirs."""
    z = (seed + run) & U64
    z ^= (stream * 0x9E3779B97F4A7C15) & U64
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & U64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & U64
    return z ^ (z >> 31)


def rotl(x, n):
    return ((x << n) | (x >> (64 - n))) & U64


class MotorLog:
    """`motor-log.csv` as `shared-types/runtime/src/motor_log.rs` writes it: appended to,
    one flushed line per event."""

    def __init__(self, run_dir):
        path = os.path.join(run_dir, "motor-log.csv")
        new = not os.path.exists(path)
        self.file = open(path, "a", encoding="utf-8")
        if new:
            self.file.write(MOTOR_LOG_HEADER)
            self.file.flush()

    def record(self, event, seq, command=None):
        now = time.monotonic_ns()
        if command is None:
            fields = (0, 0, 0, 0.0, 0.0, 0)
        else:
            fields = (command.stamp_ns, command.deadline_ns, command.duration_ms,
                      command.wheel_speed[0], command.wheel_speed[1], command.flags)
        stamp, deadline, duration, left, right, flags = fields
        speed = lambda v: f"{0.0 if abs(v) < 5e-5 else v:.4f}"  # noqa: E731  (no "-0.0000")
        self.file.write(f"{event},{now},{seq},{stamp},{deadline},{duration},{speed(left)},"
                        f"{speed(right)},{flags}\n")
        self.file.flush()


class Bridge:
    """One robot's bridge: its ports, its world and what it holds of the set's answers."""

    def __init__(self, config, run_dir, world_factory, resume):
        self.began = time.monotonic()
        self.config = config
        self.run_dir = run_dir
        run = config.get("run", {})
        self.robot = config["robot"]
        self.realtime = run.get("clock", "lockstep") == "realtime"
        self.period_ns = int(float(run.get("period_ms", 20.0)) * 1e6)
        self.resend_ns = int(run.get("lockstep_resend_ms", 20)) * 1_000_000
        self.runs = int(run.get("runs", 1))
        self.seed = int(run.get("seed", 0))
        self.world_config = config["world"]
        self.resume = resume
        self.mode = RESUMED if resume else FRESH
        seed = seed_for_run(self.seed, 0)
        if resume:
            # A respawned bridge draws other noise than the one it replaces.
            seed = seed_for_run(self.seed, resume.run) ^ rotl(resume.seq, 17)
        self.world = world_factory(seed)
        self.world_factory = world_factory
        prefix = config.get("ipc", {}).get("prefix") or streams.default_prefix(self.robot)
        try:
            self.node = streams.open_node(prefix, f"phototaxis/{self.robot}/bridge")
            opened = {n: streams.Stream(self.node, self.robot, n) for n in
                      ("frame", "motor", "episode", "safety", "control", "lifecycle")}
            self.frames = opened["frame"].outbox()
            self.lifecycle = opened["lifecycle"].outbox()
            self.motors = opened["motor"].inbox()
            self.verdicts = opened["episode"].inbox()
            self.safety = opened["safety"].inbox()
            self.control = opened["control"].inbox()
        except Exception as e:  # iceoryx2's errors have no common base class
            log(f"error: robot {self.robot!r}: cannot open its streams: {e!r}")
            sys.exit(EXIT_IPC_FAILURE)
        self.motor_log = MotorLog(run_dir)
        self.current = None
        self.last_sent_ns = 0
        self.motor = None
        self.verdict = None
        self.safe_stop = False
        self.hold = False
        self.stop_reason = 0
        self.running = False
        self.done = False
        self.episode = 1
        self.run = 0
        self.seq = 0
        # Real time: the wheels' targets hold until this instant (0: stopped).
        self.drive_until_ns = 0
        self.physics_ns = 0
        self.resends = 0
        self.timer = LoopTimer(self.period_ns if self.realtime else 0)

    # --- the set's answers --------------------------------------------------------------

    def drain(self):
        """Takes what arrived; returns (start, stop, safe stop began)."""
        start = stop = False
        for c in self.control.drain():
            if c.kind == CONTROL_START:
                start = True
            elif c.kind == CONTROL_STOP:
                stop = True
        was_stopped = self.safe_stop
        for s in self.safety.drain():
            self.safe_stop = s.stopped != 0
            self.hold = s.held != 0
            self.stop_reason = s.reason
        seq = self.current.seq if self.current is not None else None
        for m in self.motors.drain():
            if m.seq == seq:
                self.motor = m
                self.timer.command_taken(self.current.stamp_ns, m, time.monotonic_ns())
        for v in self.verdicts.drain():
            if v.seq == seq:
                self.verdict = v
        return start, stop, self.safe_stop and not was_stopped

    def answered(self):
        return self.motor is not None and self.verdict is not None

    def drivable(self, now_ns):
        m = self.motor
        if m is None or self.safe_stop or now_ns > m.deadline_ns:
            return None
        return m

    # --- frames -------------------------------------------------------------------------

    def publish(self, flags):
        self.lamp_for_episode()
        now = time.monotonic_ns()
        self.world.forward()
        light = self.world.readings()
        pose = self.world.pose()
        flags |= self.world.contact_flags(pose)
        frame = p.RawFrame(seq=self.seq, stamp_ns=now, episode=self.episode, flags=flags,
                           run=self.run)
        frame.light[:] = light
        frame.pose[:] = pose
        self.send(frame)

    def send(self, frame):
        self.frames.send(frame)
        self.timer.frame_published(frame.stamp_ns)
        self.current = frame
        self.last_sent_ns = frame.stamp_ns
        self.motor = self.verdict = None

    def resend(self, now):
        frame = p.RawFrame.from_buffer_copy(self.current)
        frame.stamp_ns = now
        self.frames.send(frame)
        self.last_sent_ns = now
        self.resends += 1

    def lamp_for_episode(self):
        moves = self.world_config.get("lamp_moves")
        position = self.world_config["lamp_position"]
        if moves and self.episode >= moves["from_episode"]:
            position = moves["position"]
        lamp = self.world.lamp()
        if abs(lamp[0] - position[0]) > 1e-6 or abs(lamp[1] - position[1]) > 1e-6:
            self.world.set_lamp(position)

    def first_frame(self):
        self.motor_log.record("start", 0)
        self.running = True
        self.seq, self.episode, self.run = 0, 1, 0
        self.world.place_at_start()
        self.publish(p.RawFrame.PLACED)

    def resume_from(self, last):
        self.running = True
        self.seq, self.episode, self.run = last.seq, last.episode, last.run
        x, y, heading = last.pose
        if all(v == v for v in (x, y, heading)):  # not NaN
            self.world.set_pose(x, y, heading)
        self.lamp_for_episode()
        self.motor_log.record("start", last.seq)
        log(f"resumed at step {last.seq}, episode {last.episode}")
        frame = p.RawFrame.from_buffer_copy(last)
        frame.stamp_ns = time.monotonic_ns()
        self.send(frame)

    def step(self, now):
        """Carries out the answer held for the current frame, then publishes the next."""
        drivable = self.drivable(now)
        verdict, motor = self.verdict, self.motor
        self.motor = self.verdict = None
        if verdict is None or (self.realtime and motor is None):
            self.timer.unanswered(self.current.stamp_ns, now)
        if verdict is None:
            # Real time, no verdict in time: nothing is driven.
            self.seq += 1
            self.publish(p.RawFrame.IDLE)
            return
        if verdict.flags & EPISODE_RUN_COMPLETE:
            if verdict.run + 1 >= self.runs:
                self.world.stop()
                self.motor_log.record("stop", self.seq)
                self.done = True
                log(f"run complete at step {self.seq}: motors stopped")
                return
            self.run = verdict.run + 1
            self.world = self.world_factory(seed_for_run(self.seed, self.run))
            self.episode, self.seq = 1, self.seq + 1
            self.world.place_at_start()
            self.publish(p.RawFrame.PLACED)
            return
        self.episode = verdict.next_episode
        if verdict.verdict != VERDICT_CONTINUE:
            self.world.stop()
            self.drive_until_ns = 0
            self.lamp_for_episode()
            self.world.place_at_start()
            flags = p.RawFrame.PLACED
        elif drivable is not None and not drivable.flags & p.MotorCommand.STOP:
            self.motor_log.record("drive", drivable.seq, drivable)
            if self.realtime:
                self.world.drive(drivable.wheel_speed)
                self.drive_until_ns = min(now + drivable.duration_ms * 1_000_000,
                                          drivable.deadline_ns)
            else:
                self.world.drive_for(drivable.wheel_speed, drivable.duration_ms)
            flags = 0
        else:
            if drivable is not None:
                self.motor_log.record("stop", drivable.seq, drivable)
            elif motor is not None and self.safe_stop:
                pass  # the safe stop was logged when it began
            self.world.stop()
            self.drive_until_ns = 0
            flags = p.RawFrame.IDLE
        self.seq += 1
        self.publish(flags)

    # --- real time physics --------------------------------------------------------------

    def advance_physics(self, now):
        """Steps the physics up to the wall clock, ending a drive at its end or deadline."""
        dt_ns = int(self.world.model.opt.timestep * 1e9)
        if self.physics_ns == 0:
            self.physics_ns = now
        while self.physics_ns + dt_ns <= now:
            n = (now - self.physics_ns) // dt_ns
            if self.drive_until_ns and self.drive_until_ns <= self.physics_ns:
                self.world.stop()
                self.drive_until_ns = 0
            if self.drive_until_ns:
                n = max(1, min(n, (self.drive_until_ns - self.physics_ns) // dt_ns))
            self.world.step(n)
            self.physics_ns += n * dt_ns

    # --- the loop -----------------------------------------------------------------------

    def report(self, state):
        self.lifecycle.send(p.Lifecycle(stamp_ns=time.monotonic_ns(), generation=0,
                                        pid=os.getpid(), role=ROLE_BRIDGE, state=state,
                                        mode=self.mode))

    def serve(self):
        waitset = iox2.WaitSetBuilder.new().signal_handling_mode(
            iox2.SignalHandlingMode.HandleTerminationRequests).create(iox2.ServiceType.Ipc)
        inboxes = (self.motors, self.verdicts, self.safety, self.control)
        guards = [waitset.attach_notification(i.listener) for i in inboxes]
        self.report(p.Lifecycle.READY)
        if self.resume is not None:
            self.resume_from(self.resume)
        next_tick = time.monotonic_ns() + self.period_ns
        while True:
            if self.realtime:
                timeout = max(next_tick - time.monotonic_ns(), 0) / 1e9
            else:
                timeout = SIGNAL_LOOK_S
            result = waitset.wait_and_process_with_timeout(iox2.Duration.from_secs_f64(timeout))
            if result[1] in (iox2.WaitSetRunResult.TerminationRequest,
                             iox2.WaitSetRunResult.Interrupt):
                break
            for inbox in inboxes:
                inbox.consume_wakeups()
            start, stop, safe_stop_began = self.drain()
            now = time.monotonic_ns()
            if safe_stop_began and self.running:
                self.world.stop()
                self.drive_until_ns = 0
                self.motor_log.record("stop", self.seq, self.motor)
                if self.stop_reason != REASON_NOT_RUNNING:
                    log(f"safe stop at step {self.seq}: motors stopped")
            if stop:
                log(f"stop requested at step {self.seq}: motors stopped")
                break
            if not self.running:
                if start:
                    self.first_frame()
                    next_tick = time.monotonic_ns() + self.period_ns
                continue
            if self.done:
                continue
            if self.realtime:
                self.advance_physics(now)
                if now >= next_tick:
                    next_tick += self.period_ns
                    if next_tick <= now:  # a late loop does not catch up in a burst
                        next_tick = now + self.period_ns
                    self.step(now)
                continue
            paced = self.hold and now - self.last_sent_ns < self.resend_ns
            if self.answered() and not paced:
                self.step(now)
            elif now - self.last_sent_ns > self.resend_ns or start:
                self.resend(now)
        del guards
        self.world.stop()
        self.motor_log.record("stop", self.seq)
        log(f"ending at step {self.seq} ({self.resends} frames sent again): motors stopped")
        try:
            self.timer.write(self.run_dir)
        except OSError as e:
            log(f"cannot write latency.csv: {e}")
        self.report(p.Lifecycle.STOPPING)
        self.write_usage()
        return EXIT_OK

    def write_usage(self):
        """What this process used (`usage/bridge-<pid>.toml`, as measure.rs writes it)."""
        used = resource.getrusage(resource.RUSAGE_SELF)
        usage = {"role": "bridge", "pid": os.getpid(),
                 "wall_s": time.monotonic() - self.began, "user_s": used.ru_utime,
                 "system_s": used.ru_stime, "peak_rss_kib": used.ru_maxrss,
                 "program": os.path.realpath(sys.argv[0])}
        folder = os.path.join(self.run_dir, "usage")
        try:
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, f"bridge-{os.getpid()}.toml"), "w",
                      encoding="utf-8") as f:
                f.write(tomli_w.dumps(usage))
        except OSError as e:
            log(f"cannot write the usage file: {e}")
