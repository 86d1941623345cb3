"""Plan from a given configuration to a book pose of your own: the middle compartment's pose, 3 cm further in and
turned by 10 degrees about the vertical. The pose is resolved onto the explicit chart's branch.

    python examples/plan_to_book_pose.py [--max-iterations 3000]
"""

import argparse

import numpy as np

import workbench as wb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-iterations", type=int, default=3000)
    args = parser.parse_args()

    ws = wb.load_workspace()
    start = ws.scene.compartments["T"].q  # any configuration on the grasp manifold, (14,) rad
    goal = ws.scene.compartments["M"].book_pose.copy()  # a book pose, (4, 4) in the world frame
    c, s = np.cos(np.radians(10)), np.sin(np.radians(10))
    goal[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ goal[:3, :3]
    goal[0, 3] += 0.03
    motion = wb.plan(wb.PlanRequest(start, goal, "explicit", "euclidean", budget=600, seed=0,
                                     max_iterations=args.max_iterations), ws)
    if not motion.success:
        raise SystemExit(f"no motion: {motion.message}")
    reached = ws.robot.book_pose(motion.q[-1])
    print(f"reached the book pose to {1000 * np.linalg.norm(reached[:3, 3] - goal[:3, 3]):.3f} mm; "
          f"induced length {motion.lengths['euclidean']:.3f} (Euclidean); verified: {motion.verification}")


if __name__ == "__main__":
    main()
