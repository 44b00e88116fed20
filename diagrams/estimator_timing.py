"""Wall time of one EKF update (`model.ekf.advance`: predict, the IMU channels, and the world
messages due, re-propagating a late one), median and p99 per sensor suite, on the trench
scenario's model with the sensing study's settings: the estimator's share of the 10 ms sample
and of the NMPC's 40 ms sample (`dozer_drake.apps.bench.estimator`, which the benchmark prints
after its table).

    python diagrams/estimator_timing.py [--samples N]
"""

import argparse

from dozer_drake.apps.bench.estimator import estimator_rows, format_estimator

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=2000)
    args = parser.parse_args()
    print(format_estimator(estimator_rows(samples=args.samples)))
