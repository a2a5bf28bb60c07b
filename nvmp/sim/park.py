"""Park and neutral: the small state machine between the settled platform and a driven one.

The settled (park) pose lies below the heave software range (heave 0 vs 0.0506 m), so the
platform only ever goes there by pure heave from neutral, the way the hardware settles::

    NORMAL --park--> TO_PARK (to neutral, full pipeline) --arrived--> SETTLING (pure heave down)
           --arrived--> PARKED
    SETTLING / PARKED --any input--> RISING (pure heave up to neutral) --arrived--> NORMAL
    TO_PARK --any input--> NORMAL

Pure heave between park and neutral is legal by construction of the geometry, and on that
stretch (RISING, SETTLING, PARKED) clamping and scaling are bypassed: they would lift heave to
the software minimum. Only NORMAL lets the machine state's source drive; every other phase goes
to neutral or park at RETURN_SPEED. The transitions are pure functions of the phase; the session
applies them under its lock.
"""

from __future__ import annotations

from enum import Enum

# "Proceed to neutral" and "Park" move at this fraction of the velocity limits: brisk, not violent.
RETURN_SPEED = 0.5


class Phase(Enum):
    RISING = "rising"
    NORMAL = "normal"
    TO_PARK = "to park"
    SETTLING = "settling"
    PARKED = "parked"

    @property
    def pure_heave(self) -> bool:
        """On the stretch between park and neutral: clamping and scaling are bypassed."""
        return self in (Phase.RISING, Phase.SETTLING, Phase.PARKED)

    @property
    def heads_for(self) -> str | None:
        """Where a phase other than NORMAL takes the platform: "neutral" or "park"."""
        if self in (Phase.RISING, Phase.TO_PARK):
            return "neutral"
        if self in (Phase.SETTLING, Phase.PARKED):
            return "park"
        return None


def on_park(phase: Phase) -> Phase:
    """Park was asked for: a rise turns back where it is (it is on the pure-heave stretch)."""
    if phase is Phase.RISING:
        return Phase.SETTLING
    if phase in (Phase.SETTLING, Phase.PARKED):
        return phase
    return Phase.TO_PARK


def on_input(phase: Phase) -> Phase:
    """Any input that drives the platform: a settled one rises first, a park under way stops."""
    if phase in (Phase.SETTLING, Phase.PARKED):
        return Phase.RISING
    if phase is Phase.TO_PARK:
        return Phase.NORMAL
    return phase


def on_arrival(phase: Phase) -> Phase:
    """The platform arrived (at rest) where the phase heads for: on to the next phase."""
    return {Phase.TO_PARK: Phase.SETTLING, Phase.SETTLING: Phase.PARKED, Phase.RISING: Phase.NORMAL}.get(phase, phase)


def on_base_phase(phase: Phase, parking: bool) -> Phase:
    """Follow a Moog base's park/rise phase through our own, never with a jump.

    The base sees our pose as its feedback and advances its own phase as we arrive, so both stay
    in step: its parking takes us to neutral (full pipeline) and then down by pure heave; its
    rising takes us up by pure heave."""
    if parking and phase is Phase.NORMAL:
        return Phase.TO_PARK
    if parking and phase is Phase.RISING:
        return Phase.SETTLING  # already on the pure-heave stretch
    if not parking:
        return on_input(phase)
    return phase
