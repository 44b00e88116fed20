"""Prints the NMPC prediction model's error against a fine integration for several RK4
substep counts (what `nmpc.model.substeps` buys)."""

from dozer_drake.parameters import MachineParams
from dozer_drake.model.prediction import substep_study

if __name__ == "__main__":
    print("substeps  theta error (rad)  pressure error (MPa)  spool error")
    for row in substep_study(MachineParams()):
        print(f"{row['substeps']:8d}  {row['theta_error_max_rad']:17.2e}  "
              f"{row['pressure_error_max_mpa']:20.3f}  {row['spool_error_max']:11.2e}")
