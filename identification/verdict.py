"""One verdict for every identifier: did the solver converge, and does the model explain the data?

Every ``workbench identify`` result carries a :class:`Verdict`:

* ``converged``: the solver reached a minimum (its own criterion; a swarm, which has none, converges
  when its best cost stopped improving over its last iterations);
* ``validated``: the residual tests pass at ``alpha = 0.01`` (whiteness of the prediction errors,
  their independence of the input) and, where the record lets the noise level be estimated, the fit
  reaches it;
* ``warnings``: each failed check in words, with what it suggests.

The exit code follows (:data:`workbench.errors.EXIT_OK` only when validated,
:data:`~workbench.errors.EXIT_NOT_VALIDATED` when an estimate exists but is not validated), and
``success`` in the JSON means ``converged and validated``: a fit we cannot vouch for is never a success.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from identification.residuals import ResidualAnalysis
from workbench.errors import EXIT_NOT_VALIDATED, EXIT_OK

VALIDATION_ALPHA = 0.01


@dataclass(frozen=True)
class Verdict:
    """The outcome of an identification in three fields (see the module notes).

    Attributes
    ----------
    converged : bool
        The solver reached a minimum.
    validated : bool
        Every validation check passed (implies nothing about ``converged``; :attr:`success` joins both).
    warnings : tuple of str
        Each failed check, in words, with what it suggests.
    checks : dict
        Name -> passed, for each validation check that was run.
    """

    converged: bool
    validated: bool
    warnings: tuple[str, ...] = ()
    checks: dict = field(default_factory=dict)

    @property
    def success(self) -> bool:
        """Converged and validated."""
        return bool(self.converged and self.validated)

    @property
    def exit_code(self) -> int:
        """:data:`~workbench.errors.EXIT_OK` when a success, else :data:`~workbench.errors.EXIT_NOT_VALIDATED`."""
        return EXIT_OK if self.success else EXIT_NOT_VALIDATED

    def to_json(self) -> dict:
        """``converged``, ``validated``, ``success``, ``warnings`` and ``checks``."""
        return {"converged": bool(self.converged), "validated": bool(self.validated), "success": self.success,
                "warnings": list(self.warnings), "checks": {k: bool(v) for k, v in self.checks.items()}}

    def report(self) -> str:
        """Lines for the printed report: the verdict, then one line per warning."""
        if self.success:
            head = "verdict: converged and validated"
        elif not self.converged:
            head = "verdict: NOT converged" + ("" if self.validated else ", NOT validated")
        else:
            head = "verdict: converged, NOT validated"
        return "\n".join([head, *(f"warning: {w}" for w in self.warnings)])


def verdict(converged: bool, checks: dict[str, tuple[bool, str]], warnings=()) -> Verdict:
    """A :class:`Verdict` from named checks ``{name: (passed, warning if it failed)}`` and extra warnings.

    ``validated`` is true when every check passed; the failed checks' warnings come first, then
    ``warnings`` (doubts that do not fail validation by themselves, such as a poorly determined parameter).
    """
    failed = [message for passed, message in checks.values() if not passed]
    return Verdict(converged=bool(converged), validated=all(passed for passed, _ in checks.values()),
                   warnings=tuple([*failed, *warnings]), checks={k: bool(v[0]) for k, v in checks.items()})


def residual_checks(analysis: ResidualAnalysis, model_hint: str = "", input_hint: str = "") -> dict:
    """The whiteness and input-independence checks of a residual analysis, each with its warning.

    Parameters
    ----------
    analysis : ResidualAnalysis
        From :func:`identification.residuals.residual_analysis` (its ``alpha`` is the level).
    model_hint, input_hint : str
        What a failed test suggests for this model (e.g. "more masses, or a noise model"; "a delay").
    """
    a = analysis
    white = (a.white, f"residuals are not white (whiteness p = {a.whiteness_p_value:.2g} < alpha = {a.alpha:g}): "
                      f"the model leaves structure in the data" + (f"; try {model_hint}" if model_hint else ""))
    independent = (a.independent, f"residuals depend on the input (independence p = {a.independence_p_value:.2g} "
                                  f"< alpha = {a.alpha:g}): the input-output dynamics are not all explained"
                                  + (f"; try {input_hint}" if input_hint else ""))
    return {"residuals_white": white, "residuals_independent_of_input": independent}
