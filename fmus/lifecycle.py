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
#: the file of an FMU's resources in which cmgsim's build records the GUID it stamped (orchestrator/build.py),
#: which a slave puts into its serialized states
GUID_FILE = "cmgsim_guid.txt"


#: what a host gets, situation by situation: the README's and each FMU's documentation say it from here
WHAT_A_HOST_GETS = (
    ("a call its state does not allow: fmi2DoStep before fmi2ExitInitializationMode or after fmi2Terminate, "
     "fmi2GetReal before fmi2EnterInitializationMode, fmi2SetupExperiment after it, ... (the table below)",
     "**fmi2Error** and a message naming the call and the state; the instance stays in its state, nothing changed"),
    ("a fixed parameter set after fmi2ExitInitializationMode (the hardware, the law, the inertia, the initial "
     "and target attitudes)",
     "**fmi2Error** at that set; the value is not stored and the instance steps on"),
    ("a tunable parameter set between steps (the steering laws' gains and thresholds, the controller's gains)",
     "applied at once, the state kept; a value the model refuses (k = -1): **fmi2Error** at that set, the old "
     "value kept"),
    ("a NaN or infinite value set, into an input or a parameter",
     "**fmi2Error** at that set, no value of it stored"),
    ("a value reference of no variable or of another type, or an output set",
     "**fmi2Error** at that call, nothing changed"),
    ("a parameter the model refuses when initialization ends (law = 99, h_wheel[i] <= 0, an inertia that is not "
     "positive definite)",
     "fmi2ExitInitializationMode, or an fmi2GetReal of an output before it: **fmi2Error**, the message naming the "
     "variable and its value; the instance is then in the error state: fmi2GetXXX (the outputs NaN), "
     "fmi2GetFMUstate, fmi2SetFMUstate, fmi2Reset and fmi2FreeInstance are allowed, the rest refused"),
    ("a step that fails (a disturbance that overflows the state)",
     "fmi2DoStep: **fmi2Discard**, fmi2GetBooleanStatus(fmi2Terminated) true, "
     "fmi2GetRealStatus(fmi2LastSuccessfulTime) the step's start; the outputs are those of that time (the state "
     "step failed: fmi2GetXXX, fmi2Terminate, fmi2GetFMUstate, fmi2SetFMUstate, fmi2Reset, fmi2FreeInstance)"),
    ("fmi2DeSerializeFMUstate of bytes that are not a whole serialized state of this FMU, as built",
     "**fmi2Error** naming why (not a state, truncated, another model or another build, another format "
     "version); a state whose content does not fit (a variable missing or of another shape): fmi2SetFMUstate "
     "**fmi2Error**; the instance as it was"),
    ("a call the model description does not declare (directional derivatives, input and output derivatives, "
     "fmi2CancelStep)",
     "**fmi2Error**, nothing changed"),
    ("the host process's exit, after any of these, with or without dlclose of the binary",
     "a clean exit (pythonfmu 0.7 alone aborts plain C and fmpy hosts at exit)"),
)


def _cells():
    return [[call] + [("x" if s in ALLOWED[call] else "") for s in STATES[:-1]] for call in ALLOWED]


def host_guide_markdown() -> str:
    """The README's block: what a host gets, and the states each call is allowed in."""
    rows = ["| what the host does | what it gets |", "|---|---|"]
    rows += [f"| {what} | {gets} |" for what, gets in WHAT_A_HOST_GETS]
    rows += ["", "The calls each state allows (FMI 2.0.4, section 4.2.4; fatal allows none, and fmi2FreeInstance "
             "there releases only the front's memory):", "",
             "| call | " + " | ".join(STATES[:-1]) + " |", "|---|" + "---|" * (len(STATES) - 1)]
    rows += ["| " + " | ".join(r) + " |" for r in _cells()]
    return "\n".join(rows) + "\n"


def host_guide_html() -> str:
    """The same for an FMU's documentation/index.html."""
    import html
    import re
    bold = lambda text: re.sub(r"\*\*(.*?)\*\*", r"<b>\1</b>", html.escape(text))
    rows = "\n".join(f"<tr><td>{bold(what)}</td><td>{bold(gets)}</td></tr>" for what, gets in WHAT_A_HOST_GETS)
    states = "".join(f"<th>{s}</th>" for s in STATES[:-1])
    calls = "\n".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in _cells())
    return (f"<table><tr><th>what the host does</th><th>what it gets</th></tr>\n{rows}</table>\n"
            f"<p>The calls each state allows (FMI 2.0.4, section 4.2.4; fatal allows none):</p>\n"
            f"<table><tr><th>call</th>{states}</tr>\n{calls}</table>\n")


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
