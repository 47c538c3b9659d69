"""A bad fault given with the sim adapter's configuration is the user's mistake, not a crash."""

import pytest

from adapters.base import make_adapter
from adapters.base import AdapterConfigError
from simulator import FaultSpec


@pytest.mark.parametrize("fault, culprit", [
    (FaultSpec(kind="bogus"), "bogus"),
    (FaultSpec(kind="freeze", channel="no_such_sensor"), "no_such_sensor"),
    (FaultSpec(kind="stuck_actuator", channel="no_such_actuator"), "no_such_actuator"),
])
def test_unknown_fault_is_an_adapter_config_error_naming_it(engine_sim, fault, culprit):
    cell = make_adapter("sim", simulator=engine_sim, pace="max", faults=(fault,))
    with pytest.raises(AdapterConfigError, match=culprit):
        cell.open()


def test_a_known_fault_still_opens(engine_sim):
    cell = make_adapter("sim", simulator=engine_sim, pace="max",
                        faults=(FaultSpec(kind="wastegate_stuck_closed", start_s=5.0),))
    with cell:
        assert cell.read() is not None
