"""The open-loop plant with the PD test law, machine driving into a trench at 1 m/s.

Writes scenario.yaml, timeseries.npz, summary.json and figures into --out (default
out/plant_moving); with --meshcat also meshcat.html, a recording that plays offline.
"""

import argparse

from dozer_drake.outputs import run_to_folder

SCENARIO = "plant_moving"

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=f"out/{SCENARIO}", help="output folder")
    parser.add_argument("--meshcat", action="store_true", help="record a Meshcat animation")
    args = parser.parse_args()
    print(run_to_folder(SCENARIO, args.out, use_meshcat=args.meshcat).report())
