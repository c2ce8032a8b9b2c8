"""The mobile manipulator's scenario, under its former names: see :mod:`nonholo.scenario`.

A TOML file with an ``[arm]`` table is read by the one parser,
:func:`nonholo.scenario.parse_scenario`, into the one :class:`nonholo.scenario.Scenario` type
(its tables and keys are listed there). ``ManipulatorScenario`` is an alias of that type and
``parse`` of that parser.
"""

from __future__ import annotations

from nonholo.scenario import EE_REFERENCES, Scenario, parse_scenario

__all__ = ["EE_REFERENCES", "ManipulatorScenario", "parse"]

#: The former name of :class:`nonholo.scenario.Scenario` for a file with ``[arm]``.
ManipulatorScenario = Scenario
#: The former name of :func:`nonholo.scenario.parse_scenario`.
parse = parse_scenario
