"""Example dry-friction systems: every analysis of jaxwheel runs each of them.

- [`jaxwheel.systems.CoulombOscillator`][]: a mass on a spring with dry friction.
- [`jaxwheel.systems.BeltOscillator`][]: a mass on a spring dragged by a belt.
- [`jaxwheel.systems.FrictionChain`][]: masses with friction, coupled by springs
  (several contacts).
- [`jaxwheel.systems.WheelsetSystem`][]: the wheelset of docs/model.md.
- [`jaxwheel.systems.Vehicle`][]: the wheelset under a car body, on an irregular
  track, with or without a [`jaxwheel.systems.Flange`][] contact.
"""

from .._systems.flange import Flange as Flange
from .._systems.oscillators import (
    BeltOscillator as BeltOscillator,
    CoulombOscillator as CoulombOscillator,
    FrictionChain as FrictionChain,
)
from .._systems.vehicle import Vehicle as Vehicle
from .._wheelset.system import WheelsetSystem as WheelsetSystem


__all__ = [
    "BeltOscillator",
    "CoulombOscillator",
    "Flange",
    "FrictionChain",
    "Vehicle",
    "WheelsetSystem",
]
