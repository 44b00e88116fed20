"""ConstantSource: a constant vector whose readers are computed once per run."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class ConstantSource(LeafSystem):
    """A constant vector output, held as the system's numeric parameter.

    Drake's ConstantVectorSource declares its output with the default prerequisites (every
    source, time included), so whatever reads it is computed again at every change of time:
    on every derivative evaluation. This output depends on its parameter alone, so a Python
    system reading it (`EdgeForceOnBlade`) is computed once per run.

    Output ports:
      y0: the value (the port's name as ConstantVectorSource's, so either can stand in).
    Numeric parameter: the value (`set_value` changes it in a Context).
    """

    def __init__(self, value):
        super().__init__()
        value = np.asarray(value, dtype=float)
        self._index = self.DeclareNumericParameter(BasicVector(value))
        self.DeclareVectorOutputPort("y0", len(value), self._calc,
                                     prerequisites_of_calc={self.all_parameters_ticket()})

    def set_value(self, context, value) -> None:
        """Sets the value in `context` (this system's own)."""
        context.get_mutable_numeric_parameter(self._index).SetFromVector(value)

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFrom(context.get_numeric_parameter(self._index))
