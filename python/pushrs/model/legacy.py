"""Model files of formats 1-5: their configs in today's settings, or the retired setting that
refuses them (docs/data-format.md, docs/predictor-retired.md)."""

from __future__ import annotations


class RetiredSetting(ValueError):
    """A model file's setting that this version no longer has (its message names it)."""


RETIRED = (
    (lambda c: c.get("memory") is not None, "the retired 'memory' expert"),
    (lambda c: bool(c.get("table_expert", False)), "the retired table-contact expert"),
    (lambda c: c.get("balloon") is not None, "the retired balloon bandwidths"),
    (lambda c: c.get("warm_start", "off") != "off" and c.get("search", "de") == "newton",
     "the retired Newton warm start"),
    (lambda c: c.get("bandwidth") == "silverman-moving",
     "the retired 'silverman-moving' bandwidth rule"),
    (lambda c: c.get("contact_constraint") == "correct",
     "the retired 'correct' contact constraint"),
    (lambda c: (c.get("contact_constraint", "off") == "off" and c.get("non_penetration", True)
                and c.get("penetration_fallback", "least") == "push-out"),
     "the retired 'push-out' non-penetration fallback"),
)
"""The settings of model files of formats 1-5 that no longer exist: ``(used(config), what)``
(their measurements: docs/predictor-retired.md)."""

LEGACY_CONFIG = {"contact_constraint": "off", "search": "de", "local_linear": None}
"""Values of the settings added since model format 1, for files that do not record them: the
values those files predicted with (DE was the only search of format 1, the conditionals local
constant), so an old file predicts as it did whatever today's defaults are."""


def legacy_config(config: dict) -> dict:
    """The config of a model file of format 1-5 in today's settings.

    A file's ``non_penetration`` (on unless recorded off) with the ``"off"`` contact
    constraint and the ``"least"`` fallback is the ``"least"`` contact rule; under
    ``"rescore"`` non-penetration had no effect. Settings added since the file was written take
    :data:`LEGACY_CONFIG`'s values.

    Raises:
        RetiredSetting: naming the first of :data:`RETIRED` that the file used.
    """
    for used, what in RETIRED:
        if used(config):
            raise RetiredSetting(what)
    out = {**LEGACY_CONFIG, **config}
    if out["contact_constraint"] == "off" and out.pop("non_penetration", True):
        out["contact_constraint"] = "least"
    for name in ("non_penetration", "penetration_fallback", "memory", "table_expert",
                 "warm_start", "balloon"):
        out.pop(name, None)
    return out
