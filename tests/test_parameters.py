"""MachineParams and its parts: defaults, derived values and construction-time validation."""

import math

import pytest

from dozer_drake.build.scenario_physics import check_machine
from dozer_drake.parameters import (
    ArmParams,
    CylinderParams,
    MachineParams,
    OpeningTable,
    ValveParams,
)


def test_defaults_construct_and_nest():
    params = MachineParams()
    assert isinstance(params.valve, ValveParams)
    assert isinstance(params.cylinder, CylinderParams)
    assert isinstance(params.arm, ArmParams)
    # Each instance gets its own mutable lists (default_factory, not a shared default).
    other = MachineParams()
    assert params.arm.working_range_rad is not other.arm.working_range_rad
    assert params.valve.table_pa.opening is not other.valve.table_pa.opening


def test_derived_areas_and_flow_coefficient_by_hand():
    cyl, valve = CylinderParams(), ValveParams()
    assert cyl.area_a_m2 == pytest.approx(math.pi * 0.055**2, rel=1e-12)
    assert cyl.area_b_m2 == pytest.approx(math.pi * (0.055**2 - 0.035**2), rel=1e-12)
    # 200 L/min at 35 bar per metering edge.
    assert valve.flow_coefficient_m3_s_sqrt_pa == pytest.approx(
        (200e-3 / 60.0) / math.sqrt(35e5), rel=1e-12)


def test_default_tables_deadbands():
    valve = ValveParams()
    assert valve.table_pa.deadband() == pytest.approx(0.15)
    assert valve.table_pb.deadband() == pytest.approx(0.15)
    assert valve.table_at.deadband() == pytest.approx(0.10)
    assert valve.table_bt.deadband() == pytest.approx(0.10)


def test_table_that_never_opens_is_refused_naming_the_field():
    blocked = OpeningTable(spool_position=[0.0, 1.0], opening=[0.0, 0.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_pa\.opening"):
        ValveParams(table_pa=blocked)


def test_default_inertia_obeys_parallel_axis_theorem():
    arm = ArmParams()
    assert arm.inertia_about_joint_kg_m2 >= arm.mass_kg * arm.com_distance_m**2


@pytest.mark.parametrize("cls, field_name, value", [
    (ArmParams, "mass_kg", 0.0),
    (ArmParams, "mass_kg", -5.0),
    (ArmParams, "com_distance_m", 0.0),
    (ArmParams, "inertia_about_joint_kg_m2", -1.0),
    (ArmParams, "l11_m", 0.0),
    (CylinderParams, "bore_m", -1.0),
    (CylinderParams, "bore_m", 0.0),
    (CylinderParams, "dead_volume_a_m3", 0.0),
    (CylinderParams, "bulk_modulus_pa", -1.2e9),
    (CylinderParams, "supply_pressure_pa", float("nan")),
    (ValveParams, "natural_frequency_rad_s", 0.0),
    (ValveParams, "rated_flow_m3_s", -1.0),
])
def test_non_positive_values_raise_naming_the_field(cls, field_name, value):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.{field_name}\b"):
        cls(**{field_name: value})


def test_negative_friction_raises_naming_the_field():
    with pytest.raises(ValueError, match=r"CylinderParams\.viscous_friction_n_s_m"):
        CylinderParams(viscous_friction_n_s_m=-1.0)


def test_cylinder_count_must_be_positive_integer():
    with pytest.raises(ValueError, match=r"CylinderParams\.count"):
        CylinderParams(count=0)
    with pytest.raises(ValueError, match=r"CylinderParams\.count"):
        CylinderParams(count=1.5)


def test_inertia_below_parallel_axis_bound_raises():
    # m d^2 = 3200 * 2.85^2 = 25992 kg m^2: 25000 is physically impossible.
    with pytest.raises(ValueError, match=r"ArmParams\.inertia_about_joint_kg_m2"):
        ArmParams(inertia_about_joint_kg_m2=25000.0)


def test_non_monotone_opening_table_raises_naming_the_table():
    bad = OpeningTable(spool_position=[0.0, 0.2, 0.5, 1.0], opening=[0.0, 0.4, 0.3, 1.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_pb\.opening"):
        ValveParams(table_pb=bad)


def test_non_increasing_breakpoints_raise_naming_the_table():
    bad = OpeningTable(spool_position=[0.0, 0.5, 0.5, 1.0], opening=[0.0, 0.1, 0.2, 1.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_at\.spool_position"):
        ValveParams(table_at=bad)


def test_opening_table_must_span_zero_to_one_and_start_closed():
    short = OpeningTable(spool_position=[0.0, 0.8], opening=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_bt\.spool_position"):
        ValveParams(table_bt=short)
    leaking = OpeningTable(spool_position=[0.0, 1.0], opening=[0.1, 1.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_pa\.opening"):
        ValveParams(table_pa=leaking)
    mismatched = OpeningTable(spool_position=[0.0, 0.5, 1.0], opening=[0.0, 1.0])
    with pytest.raises(ValueError, match=r"ValveParams\.table_pa\.opening"):
        ValveParams(table_pa=mismatched)


def test_stroke_too_short_for_working_range_raises_naming_stroke():
    # The working range [-0.2, 0.3] rad needs the cylinder to span [1.545, 2.682] m (eq. 3 by
    # hand: sqrt(2.3^2 + 3.1^2 - 2*2.3*3.1*cos(0.8 - theta))); 1.5 + 0.5 m does not.
    short = MachineParams(cylinder=CylinderParams(stroke_m=0.5))  # the data alone is valid
    with pytest.raises(ValueError, match=r"plant\.cylinder\.stroke_m \(CylinderParams\.stroke_m\)"
                                         r".*\[1\.545, 2\.682\] m"):
        check_machine(short)


def test_closed_length_longer_than_shortest_needed_raises():
    # A cylinder that is already 1.6 m long when retracted cannot reach theta = 0.3 (1.545 m).
    with pytest.raises(ValueError, match=r"model\.cylinder\.stroke_m"):
        check_machine(MachineParams(cylinder=CylinderParams(closed_length_m=1.6, stroke_m=1.1)),
                      "model")


def test_rod_not_thinner_than_bore_raises():
    with pytest.raises(ValueError, match=r"CylinderParams\.rod_m"):
        CylinderParams(rod_m=0.110)
    with pytest.raises(ValueError, match=r"CylinderParams\.rod_m"):
        CylinderParams(rod_m=0.2)


def test_pressure_ordering_is_enforced():
    with pytest.raises(ValueError, match=r"CylinderParams\.return_pressure_pa"):
        CylinderParams(return_pressure_pa=25e6)
    with pytest.raises(ValueError, match=r"CylinderParams\.relief_pressure_pa"):
        CylinderParams(relief_pressure_pa=19e6)


def test_static_friction_below_coulomb_raises():
    with pytest.raises(ValueError, match=r"CylinderParams\.static_friction_n"):
        CylinderParams(static_friction_n=1000.0)


def test_working_range_must_be_ordered():
    with pytest.raises(ValueError, match=r"ArmParams\.working_range_rad"):
        ArmParams(working_range_rad=[0.3, -0.2])


def test_replace_revalidates():
    params = MachineParams()
    changed = params.replace(arm=ArmParams(mass_kg=3100.0))
    assert changed.arm.mass_kg == 3100.0 and params.arm.mass_kg == 3200.0
    # Closed length + stroke beyond l11 + l12 = 5.4 m: the geometry cannot stretch that far.
    with pytest.raises(ValueError, match=r"CylinderParams\.stroke_m.*5\.400 m"):
        params.replace(cylinder=CylinderParams(stroke_m=4.0))
