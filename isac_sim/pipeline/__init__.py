"""The pipeline layer: one run of a scenario as a composition of stages over a shared context.

- :mod:`.context`: :class:`RunContext` (resolved scenario, named rng streams, cache, world,
  ground truth, radio epochs, known road height), built once by :func:`build_context`;
- stages, each a function of the context returning a result dataclass: :mod:`.radio`
  (trace, measure, locate, PEB), :mod:`.camera` (frames), :mod:`.vo`, :mod:`.fusion`
  (with :mod:`.fusion_inputs`, the radio results as the filter's measurements);
- :mod:`.scoring`: every estimate against ground truth, once;
- :mod:`.writer`: the run folder; :mod:`.run`: :func:`run_scenario`, the composition.

``run_scenario`` and ``RunResult`` load on first use, so a command that needs one stage only
(``isac-sim render`` imports :mod:`.camera`) does not import the filter and VO libraries.
"""

from .context import (RunContext, build_context, cache_dir_of, known_height, run_id, stage_rng,
                      world_seed)

__all__ = ["RunContext", "RunResult", "build_context", "cache_dir_of", "known_height", "run_id",
           "run_scenario", "stage_rng", "world_seed"]


def __getattr__(name):
    if name in ("run_scenario", "RunResult"):
        import importlib

        return getattr(importlib.import_module(".run", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
