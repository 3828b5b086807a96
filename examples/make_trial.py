#!/usr/bin/env python3
"""Writes examples/trial.csv: a scripted, seeded 30 Hz trial of the assembly
task that exercises every ITVT event (alignments and queueing, a true
cooperation with hand guidance and release, and a false cooperation that
the VT tree flags as abnormal).

Columns: t, wrist_x/y/z, ee_x/y/z (m, robot base frame), force (N).
The wrist follows minimum-jerk reaches between holds, with 3 mm Gaussian
noise; the end-effector parks, approaches the wrist after a cooperation,
and follows the hand during guidance. Regenerate with:

    python3 examples/make_trial.py > examples/trial.csv
"""
import random

RATE_HZ = 30.0
REGIONS = {
    "0": (0.45, -0.30, 0.05),
    "1": (0.45, -0.10, 0.05),
    "2": (0.65, -0.30, 0.05),
    "3": (0.65, -0.10, 0.05),
    "prep": (0.55, 0.30, 0.05),
}
EE_PARKED = (0.30, 0.10, 0.30)


def lerp(a, b, s):
    return tuple(x + (y - x) * s for x, y in zip(a, b))


def min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


class Trial:
    def __init__(self, seed=7):
        self.rng = random.Random(seed)
        self.k = 0
        self.wrist = REGIONS["prep"]
        self.ee = EE_PARKED
        self.rows = []

    def emit(self, force=0.0):
        noisy = tuple(v + self.rng.gauss(0.0, 0.003) for v in self.wrist)
        self.rows.append((self.k / RATE_HZ, *noisy, *self.ee, force))
        self.k += 1

    def hold(self, seconds, force=0.0):
        for _ in range(round(seconds * RATE_HZ)):
            self.emit(force)

    def reach(self, target, seconds, ee_follows=False, force=0.0):
        start, ee_start = self.wrist, self.ee
        n = round(seconds * RATE_HZ)
        for i in range(1, n + 1):
            s = min_jerk(i / n)
            self.wrist = lerp(start, target, s)
            if ee_follows:
                self.ee = lerp(ee_start, (target[0], target[1], target[2] + 0.05), s)
            self.emit(force)

    def approach(self, seconds, speed_mps=0.08):
        """The robot closes in on a still wrist (attractive field)."""
        for _ in range(round(seconds * RATE_HZ)):
            gap = [w - e for w, e in zip(self.wrist, self.ee)]
            dist = sum(g * g for g in gap) ** 0.5
            step = min(dist - 0.05, speed_mps / RATE_HZ)
            if step > 0:
                self.ee = tuple(e + g / dist * step for e, g in zip(self.ee, gap))
            self.emit()


def main():
    t = Trial()
    t.hold(3.0)                                 # pick a part at prep
    for region in ("1", "2"):
        t.reach(REGIONS[region], 1.0)
        t.hold(4.0)                             # align it
        t.reach(REGIONS["prep"], 1.0)
        t.hold(3.0)                             # next part
    # A failed push at 1: reach for the robot and ask for help.
    near_ee = (EE_PARKED[0] + 0.04, EE_PARKED[1], EE_PARKED[2] - 0.04)
    t.reach(near_ee, 1.2)
    t.approach(2.0)                             # cooperation, robot approaches
    t.hold(0.3, force=25.0)                     # grab it: contact
    above_1 = (0.45, -0.10, 0.12)
    t.reach(above_1, 2.0, ee_follows=True, force=25.0)  # guide it above 1
    t.hold(2.0, force=0.5)                      # let go: release, recovery push
    t.ee = EE_PARKED
    t.reach(REGIONS["prep"], 1.0)
    t.hold(3.0)
    # A false cooperation: pass the end-effector on the way to region 3.
    t.reach(near_ee, 1.2)
    t.hold(1.2)
    t.reach(REGIONS["3"], 1.2)
    t.hold(4.0)
    t.reach(REGIONS["prep"], 1.0)
    t.hold(3.0)
    t.reach(REGIONS["0"], 1.0)
    t.hold(4.0)
    t.reach(REGIONS["prep"], 1.0)
    t.hold(3.0)

    print("t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z,force")
    for row in t.rows:
        print(",".join(f"{v:.6f}" for v in row))


if __name__ == "__main__":
    main()
