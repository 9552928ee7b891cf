"""Exception hierarchy of payloadstl.

Every error a user can cause by bad input is a :class:`PayloadSTLError`; the CLI prints
its message (one or two lines) and exits with code 2, never a traceback.
"""

from __future__ import annotations


class PayloadSTLError(Exception):
    """Base class of all errors caused by bad input or an unavailable component."""


class SpecError(PayloadSTLError):
    """An STL specification that does not parse or cannot be evaluated on a trace."""


class TraceError(PayloadSTLError):
    """A trace (CSV file or mapping of columns) that is malformed."""


class ScenarioError(PayloadSTLError):
    """A scenario file with an unknown key, a wrong type or an inconsistent value."""


class ParameterError(PayloadSTLError):
    """Physical parameters that are invalid (non-positive mass, bad inertia, ...)."""


class BackendUnavailable(PayloadSTLError):
    """An optional component (simulator, solver, plotting) is not installed."""
