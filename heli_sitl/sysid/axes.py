"""The identification axes of section 4, one per stand of heli_sitl.stands: which command excites it and which
flight-log columns hold its input and its measured output.

>>> AXES["roll"]
('roll', 1, 'phi', 'delta_phi_m', 'phi_rad')
>>> AXES["heave"]
('heave', 0, 'z', 'delta_o_rad', 'z_m')
"""
from __future__ import annotations

from heli_sitl.stands import STANDS
from heli_sitl.state import COMMANDS, DELTA_COLS, OUTPUT_TO_STATE

_COLUMN_OF = {state: col for col, state in OUTPUT_TO_STATE.items()}

# axis -> (stand, input index in delta, state field, flight-log input column, flight-log output column)
AXES = {name: (name, COMMANDS.index(st.input_name), st.output_name, DELTA_COLS[COMMANDS.index(st.input_name)],
               _COLUMN_OF[st.output_name]) for name, st in STANDS.items()}
