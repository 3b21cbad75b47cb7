"""The one base class of the user's mistakes.

Every error that says the user gave something wrong (a scenario, a sweep file, a value or an option
on the command line) derives from :class:`UserError`; the command line answers those with one line
and exit status 2.  Anything else that escapes is a bug in cmgsim and is reported as one.
"""


class UserError(ValueError):
    """A mistake in what the user gave; the message names the thing at fault."""


class UsageError(UserError):
    """A mistake on the command line (exit status 2)."""


def normal_name(text: str) -> str:
    """A name as the user may type it, as cmgsim spells its names: lower case, words joined by _
    ("Scaled null-motion" is scaled_null_motion)."""
    import re
    return re.sub(r"[\s-]+", "_", text.strip().lower())


def did_you_mean(word: str, choices) -> str:
    """'; did you mean 'x'?' for the choice nearest a misspelt ``word``, or '' if none is near."""
    import difflib
    spelt = {normal_name(str(c)): str(c) for c in choices}
    near = difflib.get_close_matches(normal_name(word), list(spelt), n=1, cutoff=0.6)
    return f"; did you mean {spelt[near[0]]!r}?" if near else ""
