"""The four single-degree-of-freedom rigs of section 4 (Figure 11), as constraints on the same model
(SimOptions(stand=...), applied in heli_sitl/model.py): the rig holds every other degree of freedom, which is
"making the other inertias nearly infinite" in the paper's words.

The registry of stands: model.STAND (the compiled option codes), model.CHOICES["stand"], the command line's
--stand / --axis choices and the gap diagnosis' stand channels all come from STANDS."""
from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class Stand:
    name: str
    free_states: tuple[str, str]
    input_name: str           # the command the paper excites on this rig
    output_name: str          # what the Polhemus sensor measures for the identification
    description: str


STANDS = {
    "roll": Stand("roll", ("phi", "p"), "delta_phi", "phi", "roll about the body x axis through the CG (section 4.1)"),
    "pitch": Stand("pitch", ("theta", "q"), "delta_theta", "theta", "pitch about the body y axis (section 4.1)"),
    "yaw": Stand("yaw", ("psi", "r"), "delta_psi", "psi", "yaw about the body z axis (section 4.2)"),
    "heave": Stand("heave", ("z", "vz"), "delta_o", "z", "vertical travel only (section 4.3)"),
}
