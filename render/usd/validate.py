"""OpenUSD's own validators (``pxr.UsdValidation``) run over a stage or file."""

from __future__ import annotations

import os
from dataclasses import dataclass, field


@dataclass
class ValidationReport:
    """Outcome of :func:`validate`.

    Attributes:
        validators: Names of the validators that ran.
        errors: (validator, message) of every error.
        warnings: (validator, message) of every warning.
    """

    validators: list[str] = field(default_factory=list)
    errors: list[tuple[str, str]] = field(default_factory=list)
    warnings: list[tuple[str, str]] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors

    def __str__(self) -> str:
        lines = [f"{len(self.validators)} validators, {len(self.errors)} errors, "
                 f"{len(self.warnings)} warnings"]
        lines += [f"  error   {v}: {m}" for v, m in self.errors]
        lines += [f"  warning {v}: {m}" for v, m in self.warnings]
        return "\n".join(lines)


def validate(stage_or_path) -> ValidationReport:
    """Run every registered OpenUSD validator over a stage (or the file at a path).

    Examples:
        >>> report = validate("out/demo.usdc")  # doctest: +SKIP
        >>> report.ok, len(report.validators)    # doctest: +SKIP
        (True, 30)
    """
    from pxr import Usd, UsdValidation

    stage = stage_or_path
    if isinstance(stage_or_path, (str, os.PathLike)):
        stage = Usd.Stage.Open(os.fspath(stage_or_path))
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    ctx = UsdValidation.ValidationContext(validators)
    report = ValidationReport(validators=[v.GetMetadata().name for v in validators])
    for err in ctx.Validate(stage):
        if err.HasNoError():
            continue
        name = err.GetValidator().GetMetadata().name if err.GetValidator() else err.GetName()
        entry = (name, err.GetErrorAsString())
        if err.GetType() == UsdValidation.ValidationErrorType.Error:
            report.errors.append(entry)
        else:
            report.warnings.append(entry)
    return report


def main(argv: list[str] | None = None) -> int:
    """``python -m render.usd FILE...``: exit status 1 if any file has errors."""
    import sys

    bad = 0
    for path in (sys.argv[1:] if argv is None else argv):
        report = validate(path)
        print(f"{path}: {report}")
        bad += not report.ok
    return 1 if bad else 0
