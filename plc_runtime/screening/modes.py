"""The mode values of DCS exports (compared case-blind): a leaf with no import, so the command
line's parser can show the defaults without loading the readers (numpy, pydantic)."""

from __future__ import annotations

#: mode values that mean the controller is in automatic: automatic, cascade, remote cascade (a
#: supervisory set-point) and Honeywell's backup cascade, as DCS exports spell them (Yokogawa
#: AUT/CAS/RCAS, Emerson DeltaV and Honeywell AUTO/CAS, ...)
DEFAULT_AUTO_VALUES = ("auto", "automatic", "aut", "cas", "cascade", "casc", "rcas", "bcas")
#: mode values that mean not in automatic: manual, initialisation/local override, out of
#: service, remote output (a supervisor sets the OP), tracking, primary direct
MANUAL_VALUES = ("man", "manual", "iman", "lo", "oos", "o/s", "rout", "trk", "track", "prd")
