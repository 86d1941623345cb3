"""Stream exported 1 kHz joint trajectories to two simulated FR3 arms with stock pylibfranka, one JSON verdict per arm.

Runs INSIDE the franka-sim venv (`.ci/franka_sim_env.sh`: franka-sim 1.1.7, pylibfranka 0.21.3, numpy 1.26), never
imports the workbench. Usage:

    python stream.py CASE=EXPORT_DIR [CASE=EXPORT_DIR ...] [--hosts 127.0.0.11,127.0.0.12]

Each EXPORT_DIR is a `workbench.hardware` folder (`metadata.json` with robot_model "fr3", `left.npz`, `right.npz`:
t (M,) s, q (M, 7) rad). What happens:

1. Two franka-sim servers, one per arm, each in its own process on its own loopback address and the fixed FCI port
   1337 (libfranka cannot pick a port): Python API (the CLI binds 0.0.0.0), MuJoCo headless, motion limits enforced,
   communication constraints off (a loaded 2-core machine must not fail on lost packets), gripper off, the
   vendored collision-only FR3 model via $FR3_MJCF, and a shim that binds the state stream's UDP socket to the
   server's address (franka-sim leaves it unbound, so its datagrams would come from 127.0.0.1). Ready when
   franka-sim's own probe (health_check.check_server) has done a Connect handshake and received a state.
2. One client process per arm, both at once. For every case, in order, on a fresh connection
   (`Robot(host, RealtimeConfig.kIgnore)`: franka-sim keeps motion errors across motions of one connection):
   a minimum-jerk move from wherever the arm is to the case's first sample (within half the FR3 velocity limits,
   a quarter of the acceleration and jerk limits and, checked with franka-sim's own tables, 80 % of the
   position-dependent velocity envelope), so the commanded pose and the robot's q_d agree exactly when the case
   starts; then the case's samples with `start_joint_position_control(JointImpedance)`, the sample index advanced
   by the elapsed cycles that readOnce reports (a missed cycle skips a sample, as on the real robot),
   `motion_finished` on the last sample. A ControlException ends the case with its text (libfranka's error names)
   and `automatic_error_recovery()`; a NetworkException (a late state datagram) repeats the case once on a new
   connection. Each arm's server and client are pinned to one CPU (`_schedule` says why and how).
3. On stdout, one JSON line per arm and case: case, arm, ok (reached the end without an error), error, samples,
   sent (index of the last sample sent + 1), reached_end, missed_cycles and repeated_cycles (readOnce reported
   > 1 ms / 0 ms), homing_missed_cycles, wall_s (streaming the case), homing_s, start_offset_rad (max |q - q_start|
   of the measured q when streaming began), final_error_rad (max |q - q_last| at the end), scheduling, and
   network_error when the case was repeated; then one line per arm with "server_violations", the sim's own account
   of every abort (its log lines "motion limit violated: ..."). Exit status 0 when every client process finished
   (whatever the verdicts), 1 otherwise, with the clients' stderr and the tail of the server logs on stderr.
   SIGTERM stops the servers and clients too.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
FR3_MJCF = HERE / "fr3" / "fr3.xml"
DEFAULT_HOSTS = ("127.0.0.11", "127.0.0.12")
SIDES = ("left", "right")
FCI_PORT = 1337
DT = 1e-3
READY_TIMEOUT = 60.0
CLIENT_TIMEOUT = 600.0
# FR3 rate limits (franka_sim/limits/tables.py: POSITION_BASED_VELOCITY_LIMITS max_velocity, MAX_JOINT_ACCELERATION,
# MAX_JOINT_JERK); the homing move keeps within HOMING_VELOCITY_SHARE of the velocity limits and HOMING_RATE_SHARE of
# the acceleration and jerk limits.
FR3_DQ_MAX = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
FR3_DDQ_MAX = np.full(7, 10.0)
FR3_DDDQ_MAX = np.full(7, 5000.0)
HOMING_VELOCITY_SHARE = 0.5
HOMING_RATE_SHARE = 0.25
HOMING_ENVELOPE_SHARE = 0.8
HOMING_MIN_DURATION = 0.5
# Scheduling. A cycle lost to a busy CPU makes franka-sim extrapolate at constant acceleration, and the resumed
# stream then differences to an acceleration or jerk step of the order of the trajectory's own acceleration: measured
# on 2 cores with both arms unpinned, full-speed trajectories were aborted at random with
# joint_motion_generator_velocity/acceleration_discontinuity. Pinning each arm's server and client to one core, the
# server at nice NICE and the client (which sleeps in readOnce between cycles) at SCHED_RR RT_PRIORITY, gave 0 lost
# cycles in every run, also with other work keeping the load average at 8 (the sim then slows its clock: streaming
# took up to 3.7 x the motion's duration). Unpinned servers, or SCHED_RR servers, lost no cycles either but let the
# simulated arm's measured velocity overshoot into joint_velocity_violation. Without root the pinning stays and the
# priorities are left as they are.
RT_PRIORITY = 10
NICE = -15


def _schedule(index: int, realtime: bool) -> str:
    """Pin this process to CPU `index` (mod the CPUs it may use) and raise its priority: SCHED_RR at RT_PRIORITY
    with `realtime`, else nice NICE, where allowed. Returns the policy in effect, e.g. "cpu 1, rr 10"."""
    cpus = sorted(os.sched_getaffinity(0))
    cpu = cpus[index % len(cpus)]
    os.sched_setaffinity(0, {cpu})
    try:
        if realtime:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(RT_PRIORITY))
            return f"cpu {cpu}, rr {RT_PRIORITY}"
        os.setpriority(os.PRIO_PROCESS, 0, NICE)
    except PermissionError:
        pass
    return f"cpu {cpu}, nice {os.getpriority(os.PRIO_PROCESS, 0)}"


# ------------------------------------------------------------------------------------------------------ server


class _BindingSocketModule:
    """Stands in for the `socket` module inside franka_sim.server.state_stream: UDP sockets come out bound to
    (host, 0), so the state datagrams leave from the server's own loopback address. Everything else is `socket`."""

    def __init__(self, host: str) -> None:
        self._host = host

    def __getattr__(self, name: str) -> Any:
        return getattr(socket, name)

    def socket(self, family: int = -1, type: int = -1, *args, **kwargs) -> socket.socket:
        sock = socket.socket(family, type, *args, **kwargs)
        if family == socket.AF_INET and type == socket.SOCK_DGRAM:
            sock.bind((self._host, 0))
        return sock


def serve(host: str, index: int) -> None:
    """Run one franka-sim FR3 server on `host`:1337 until SIGTERM (blocks: physics steps in this thread), pinned to
    CPU `index`."""
    os.environ["FR3_MJCF"] = str(FR3_MJCF)
    _schedule(index, realtime=False)
    import franka_sim.server.state_stream as state_stream
    from franka_sim.franka_sim_server import FrankaSimServer

    state_stream.socket = _BindingSocketModule(host)
    server = FrankaSimServer(host=host, port=FCI_PORT, enable_vis=False, enable_gripper=False,
                             enforce_motion_limits=True, enforce_comm_constraints=False)

    def stop(signum: int, frame: object) -> None:
        server.stop()
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    server.start()


# ------------------------------------------------------------------------------------------------------ client


def homing_move(q0: np.ndarray, q1: np.ndarray) -> np.ndarray:
    """Minimum-jerk samples (K, 7) at 1 kHz from q0 to q1 (rad), at rest at both ends.

    q(t) = q0 + (q1 - q0) (10 s^3 - 15 s^4 + 6 s^5), s = t / T; its peaks are 1.875 d/T (velocity), 5.774 d/T^2
    (acceleration) and 60 d/T^3 (jerk, at the ends), d = |q1 - q0|. T is the least that keeps them within
    HOMING_VELOCITY_SHARE and HOMING_RATE_SHARE of the FR3 limits, lengthened until the velocity stays within
    HOMING_ENVELOPE_SHARE of franka-sim's position-dependent envelope at every sample.
    """
    from franka_sim.limits.tables import lower_joint_velocity_limits, upper_joint_velocity_limits

    d = np.abs(q1 - q0)
    T = max(HOMING_MIN_DURATION, float(np.max(1.875 * d / (HOMING_VELOCITY_SHARE * FR3_DQ_MAX))),
            float(np.sqrt(np.max(5.774 * d / (HOMING_RATE_SHARE * FR3_DDQ_MAX)))),
            float(np.cbrt(np.max(60.0 * d / (HOMING_RATE_SHARE * FR3_DDDQ_MAX)))))
    for _ in range(20):
        s = np.arange(int(np.ceil(T / DT)) + 1) * DT / T
        s = np.minimum(s, 1.0)[:, None]
        Q = q0 + (q1 - q0) * (10 * s**3 - 15 * s**4 + 6 * s**5)
        V = np.diff(Q, axis=0) / DT
        upper = np.array([upper_joint_velocity_limits(q) for q in Q[1:]])
        lower = np.array([lower_joint_velocity_limits(q) for q in Q[1:]])
        if np.all(V <= HOMING_ENVELOPE_SHARE * upper) and np.all(V >= HOMING_ENVELOPE_SHARE * lower):
            Q[-1] = q1
            return Q
        T *= 1.25
    raise RuntimeError(f"no homing move from {q0.round(3).tolist()} to {q1.round(3).tolist()} within the FR3 "
                       "velocity envelope")


def stream(control: Any, Q: np.ndarray, progress: dict[str, int]) -> None:
    """Send the samples Q (M, 7) rad as one joint-position motion through the ActiveControl `control`.

    The index advances by the cycles readOnce reports as elapsed (rounded to whole 1 ms cycles), so after a missed
    cycle the next command is the sample due now; the last sample carries motion_finished. `progress` is kept
    current, also when libfranka raises: "sent" (index of the last sample sent + 1), "missed_cycles" (cycles
    skipped: readOnce reported more than 1 ms), "repeated_cycles" (readOnce reported 0 ms after the first cycle).
    """
    from pylibfranka import JointPositions

    k = 0
    last = len(Q) - 1
    progress.update(sent=0, missed_cycles=0, repeated_cycles=0)
    while True:
        _, duration = control.readOnce()
        step = round(duration.to_sec() / DT)
        progress["missed_cycles"] += max(step - 1, 0)
        progress["repeated_cycles"] += step == 0 and progress["sent"] > 0
        k = min(k + step, last)
        command = JointPositions(Q[k].tolist())
        if k == last:
            command.motion_finished = True
        control.writeOnce(command)
        progress["sent"] = k + 1
        if k == last:
            return


def run_case(host: str, name: str, Q: np.ndarray) -> dict[str, Any]:
    """One case on one arm: connect, home to Q[0], stream Q (M, 7); the verdict as a dict.

    A ControlException (libfranka's verdict on the motion) ends the case with its text; a NetworkException (a
    state datagram later than libfranka's UDP timeout, seen once with the machine's load average at 8) is raised.
    """
    from pylibfranka import ControlException, ControllerMode, RealtimeConfig, Robot

    verdict = {"case": name, "ok": False, "error": None, "samples": len(Q), "sent": 0, "reached_end": False,
               "missed_cycles": 0, "repeated_cycles": 0, "homing_missed_cycles": 0, "wall_s": 0.0, "homing_s": 0.0,
               "start_offset_rad": None, "final_error_rad": None}
    robot = Robot(host, RealtimeConfig.kIgnore)
    stage, homing, progress = "homing", {}, {}
    t0 = time.perf_counter()
    try:
        q_now = np.array(robot.read_once().q)
        stream(robot.start_joint_position_control(ControllerMode.JointImpedance), homing_move(q_now, Q[0]), homing)
        verdict["homing_s"] = round(time.perf_counter() - t0, 3)
        stage = "trajectory"
        verdict["start_offset_rad"] = float(np.max(np.abs(np.array(robot.read_once().q) - Q[0])))
        t0 = time.perf_counter()
        stream(robot.start_joint_position_control(ControllerMode.JointImpedance), Q, progress)
    except ControlException as exc:
        verdict["error"] = f"{stage}: {type(exc).__name__}: {exc}"
        robot.automatic_error_recovery()
    verdict["wall_s" if stage == "trajectory" else "homing_s"] = round(time.perf_counter() - t0, 3)
    verdict.update(progress)
    verdict["homing_missed_cycles"] = homing.get("missed_cycles", 0)
    verdict["reached_end"] = verdict["sent"] == len(Q)
    verdict["ok"] = verdict["reached_end"] and verdict["error"] is None
    verdict["final_error_rad"] = float(np.max(np.abs(np.array(robot.read_once().q) - Q[-1])))
    return verdict


def drive(host: str, side: str, cases: list[tuple[str, Path]]) -> None:
    """Run every case on arm `side` against the server on `host`, printing one JSON verdict line per case.

    A case that ends in a NetworkException (the transport, not a verdict on the motion) is run once more on a new
    connection, its first error kept as "network_error"; a second one ends this client with that exception."""
    from pylibfranka import NetworkException

    policy = _schedule(SIDES.index(side), realtime=True)
    for name, folder in cases:
        with np.load(folder / f"{side}.npz", allow_pickle=False) as npz:
            Q = np.array(npz["q"], dtype=float)
        try:
            verdict = run_case(host, name, Q)
        except NetworkException as exc:
            verdict = {**run_case(host, name, Q), "network_error": f"{type(exc).__name__}: {exc}"}
        print(json.dumps({"arm": side, **verdict, "scheduling": policy}), flush=True)


# ------------------------------------------------------------------------------------------------------ orchestration


def _wait_ready(host: str, server: subprocess.Popen, log: Path) -> None:
    from franka_sim.health_check import HealthCheckError, check_server

    try:
        check_server(host, FCI_PORT, timeout=READY_TIMEOUT)
    except HealthCheckError as exc:
        raise RuntimeError(f"franka-sim server on {host} not ready ({exc}); exit code {server.poll()}; log:\n"
                           f"{log.read_text(errors='replace')[-4000:]}") from None


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _cases(specs: list[str]) -> list[tuple[str, Path]]:
    cases = []
    for spec in specs:
        name, sep, folder = spec.partition("=")
        if not sep or not name:
            raise SystemExit(f"expected CASE=EXPORT_DIR, got {spec!r}")
        path = Path(folder)
        meta = json.loads((path / "metadata.json").read_text(encoding="utf-8"))
        if meta.get("robot_model") != "fr3":
            raise SystemExit(f"{path}: robot model {meta.get('robot_model')!r}; franka-sim simulates only the FR3")
        cases.append((name, path))
    return cases


def main(argv: list[str] | None = None) -> int:
    """Orchestrate (see the module docstring); the `serve` and `drive` sub-commands are its worker processes."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["serve"]:
        serve(argv[1], int(argv[2]))
        return 0
    if argv[:1] == ["drive"]:
        drive(argv[1], argv[2], _cases(argv[3:]))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("cases", nargs="+", help="CASE=EXPORT_DIR")
    parser.add_argument("--hosts", default=",".join(DEFAULT_HOSTS), help="two loopback addresses, left,right")
    args = parser.parse_args(argv)
    cases = _cases(args.cases)
    hosts = args.hosts.split(",")
    if len(hosts) != 2:
        raise SystemExit("--hosts needs two addresses")
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))  # so that `finally` stops the rest
    logs = Path(tempfile.mkdtemp(prefix="franka-sim-"))
    servers, clients = [], []
    try:
        for index, host in enumerate(hosts):
            log = logs / f"server-{host}.log"
            with open(log, "wb") as fh:
                servers.append((subprocess.Popen([sys.executable, __file__, "serve", host, str(index)], stdout=fh,
                                                 stderr=subprocess.STDOUT, start_new_session=True), log))
        for host, (proc, log) in zip(hosts, servers, strict=True):
            _wait_ready(host, proc, log)
        specs = [f"{name}={folder}" for name, folder in cases]
        for host, side in zip(hosts, SIDES, strict=True):
            clients.append(subprocess.Popen([sys.executable, __file__, "drive", host, side, *specs],
                                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                            start_new_session=True))
        status = 0
        for proc in clients:
            out, err = proc.communicate(timeout=CLIENT_TIMEOUT)
            sys.stdout.write(out)
            if proc.returncode != 0:
                status = 1
                sys.stderr.write(err)
        for side, (_, log) in zip(SIDES, servers, strict=True):
            text = log.read_text(errors="replace")
            lines = [line.split("motion limit violated: ", 1)[1] for line in text.splitlines()
                     if "motion limit violated: " in line]
            print(json.dumps({"arm": side, "server_violations": lines}))
            if status:
                sys.stderr.write(f"--- {log}\n{text[-4000:]}\n")
        return status
    finally:
        for proc in clients:
            _stop(proc)
        for proc, _ in servers:
            _stop(proc)
        shutil.rmtree(logs, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
