"""The FMI 2.0 co-simulation state machine of the cmgsim FMUs, once: the states, which call each state
allows, and how a refusal and a serialized state are marked.

FMI 2.0.4, section 4.2.4 (the state machine of calling sequences from master to slave), without the
asynchronous states (stepInProgress, stepCanceled: these FMUs never return fmi2Pending).  Both gates
are derived from this table:

* the FMUs' linux64 binary, ``fmus/native/fmi2_front.c``, includes ``fmi2_lifecycle.h``, which
  :func:`c_header` writes (``python -m fmus.lifecycle`` rewrites it; a test holds it current);
* the slave base (fmus/base.py) checks the calls that reach its Python, which is all a host gets under
  pythonfmu's own binary (win64): there a refusal shows as a message (with loggingOn) and, for
  fmi2DoStep, as fmi2Discard.

An illegal call is refused with fmi2Error and a message naming the call and the state, and changes
nothing: the instance stays in its state, as the Modelica Association's Reference-FMUs do.  So is a
value the FMU will not take (a fixed parameter after initialization, a non-finite value, a serialized
state that is not this FMU's).  A failure of the model itself (a parameter ``configure`` refuses when
initialization ends, a state that becomes non-finite) puts the instance into the error state
(fmi2Error), or, during fmi2DoStep, into step failed (fmi2Discard), as FMI 2.0 says.
"""
from __future__ import annotations

from pathlib import Path

#: the states, in the order of their bits in fmi2_lifecycle.h (STATE_<NAME> = 1 << index)
STATES = ("instantiated", "initialization mode", "step complete", "step failed", "terminated", "error", "fatal")

_INSTANCE = frozenset(STATES) - {"fatal"}        # every state of a living instance
_SET = frozenset({"instantiated", "initialization mode", "step complete"})
_GET = frozenset({"initialization mode", "step complete", "step failed", "terminated", "error"})
_STEPPED = frozenset({"step complete", "step failed", "terminated"})

#: FMI 2.0 function -> the states it is allowed in (FMI 2.0.4, table of section 4.2.4)
ALLOWED: dict[str, frozenset] = {
    "fmi2SetDebugLogging": _INSTANCE,
    "fmi2FreeInstance": _INSTANCE,
    "fmi2SetupExperiment": frozenset({"instantiated"}),
    "fmi2EnterInitializationMode": frozenset({"instantiated"}),
    "fmi2ExitInitializationMode": frozenset({"initialization mode"}),
    "fmi2Terminate": frozenset({"step complete", "step failed"}),
    "fmi2Reset": _INSTANCE,
    **dict.fromkeys(("fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2GetString"), _GET),
    **dict.fromkeys(("fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2SetString"), _SET),
    **dict.fromkeys(("fmi2GetFMUstate", "fmi2SetFMUstate", "fmi2FreeFMUstate", "fmi2SerializedFMUstateSize",
                     "fmi2SerializeFMUstate", "fmi2DeSerializeFMUstate"), _INSTANCE),
    "fmi2GetDirectionalDerivative": _GET,
    "fmi2SetRealInputDerivatives": _SET,
    "fmi2GetRealOutputDerivatives": _STEPPED | {"error"},
    "fmi2DoStep": frozenset({"step complete"}),
    "fmi2CancelStep": frozenset(),                # only while a step is pending, which never happens here
    **dict.fromkeys(("fmi2GetStatus", "fmi2GetRealStatus", "fmi2GetIntegerStatus", "fmi2GetBooleanStatus",
                     "fmi2GetStringStatus"), _STEPPED),
}

#: the log category of a refusal (the call changed nothing); a failure is logged as logStatusError
REFUSED = "logRefused"
#: what begins a serialized state of a cmgsim FMU, and the version of its format: the first line is
#: "<MAGIC> <version> <model> <GUID> <state index> <length of what follows, bytes>", then the state as JSON
STATE_MAGIC = "cmgsim-fmu-state"
STATE_FORMAT = 1
#: the longest header line fmi2_front.c reads (model names and GUIDs are far shorter)
STATE_HEADER_MAX = 512


def mask(states) -> int:
    """The states as bits, as fmi2_lifecycle.h writes them."""
    return sum(1 << STATES.index(s) for s in states)


def refusal(call: str, state: str) -> str:
    """The message of an illegal call (the front writes the same words)."""
    allowed = ", ".join(s for s in STATES if s in ALLOWED[call]) or "no state of these FMUs"
    return f"{call} is not allowed in state {state} (allowed in: {allowed}); the call is refused and changes nothing"


def _macro(name: str) -> str:
    return name.upper().replace(" ", "_")


def c_header() -> str:
    """fmi2_lifecycle.h: the table above for fmi2_front.c."""
    lines = ["/* Generated from fmus/lifecycle.py (python -m fmus.lifecycle): do not edit. */",
             "#ifndef CMGSIM_FMI2_LIFECYCLE_H", "#define CMGSIM_FMI2_LIFECYCLE_H", ""]
    lines += [f"#define STATE_{_macro(s)} {1 << i}u" for i, s in enumerate(STATES)]
    lines += ["", f"#define N_STATES {len(STATES)}",
              "static const char *const STATE_NAMES[N_STATES] = {" + ", ".join(f'"{s}"' for s in STATES) + "};", ""]
    lines += [f"#define ALLOWED_{call} {mask(states)}u /* {', '.join(s for s in STATES if s in states) or 'none'} */"
              for call, states in ALLOWED.items()]
    lines += ["", f'#define REFUSED_CATEGORY "{REFUSED}"', f'#define STATE_MAGIC "{STATE_MAGIC}"',
              f"#define STATE_FORMAT {STATE_FORMAT}", f"#define STATE_HEADER_MAX {STATE_HEADER_MAX}", "", "#endif", ""]
    return "\n".join(lines)


#: where the header lives, beside the front that includes it
HEADER = Path(__file__).parent / "native" / "fmi2_lifecycle.h"

if __name__ == "__main__":
    HEADER.write_text(c_header(), encoding="utf-8")
    print(f"wrote {HEADER}")
