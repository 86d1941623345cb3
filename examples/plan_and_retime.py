"""Plan M -> T under the kinetic-energy metric, retime the motion within the Panda's limits and save a session.

    python examples/plan_and_retime.py [--max-iterations 3000] [--out sessions/example]
"""

import argparse

import numpy as np

import workbench as wb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-iterations", type=int, default=3000)
    parser.add_argument("--out", default=None, help="save the session in this folder")
    args = parser.parse_args()

    ws = wb.load_workspace()
    request = wb.PlanRequest("M", "T", "explicit", "kinetic", budget=600, seed=0,
                             max_iterations=args.max_iterations)
    motion = wb.run(request, ws)  # plan, post-process, verify, measure, retime
    if not motion.success:
        raise SystemExit(f"no motion: {motion.message}")
    print(f"M -> T: {len(motion.path)} waypoints, induced length {motion.lengths['kinetic']:.3f} (kinetic-energy), "
          f"{motion.lengths['euclidean']:.3f} (Euclidean); verified: {motion.verification}")
    if motion.trajectory is None:
        raise SystemExit(f"not retimed: {'; '.join(motion.notes)}")
    peak = np.max(np.abs(motion.trajectory.dq) / ws.robot.limits.dq_max)
    print(f"retimed: {motion.duration:.2f} s at 1 kHz, peak joint speed {100 * peak:.0f} % of its limit")

    if args.out:
        path = wb.save_session(wb.session_from_motions([motion], ws.scene, name="example"), args.out)
        print(f"saved {path}")


if __name__ == "__main__":
    main()
