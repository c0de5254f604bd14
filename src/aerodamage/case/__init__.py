"""The case layer: what is analysed, as validated frozen dataclasses.

* :mod:`.case` -- :class:`~.case.Case` and its parts, the derived quantities (D_R, ω0, β,
  q∞ <-> λ̄), :class:`~.case.CaseError`;
* :mod:`.schema` -- the one table of case keys (types, units, ranges, defaults,
  descriptions) and what is generated from it: the FMU's parameters, the README's table;
* :mod:`.loader` -- TOML case files and presets (``presets/*.toml``) -> Case.
"""
