"""L1 planner: factored R-Max model, value iteration, the planner collector, oracle skills.

``PlannerCollector``, ``PlannerPolicy`` / ``OptionRecorder`` / ``record_finished_options`` (the
planner on a stock TorchRL collector), ``OracleL0``, ``to_networkx`` and ``draw_graph`` are
imported lazily so that the planner itself needs only numpy.
"""
from daqn.planner.model import FactoredModel, apply_diff, diff_applies, diff_between
from daqn.planner.planner import EXPLORE, OptionChoice, RMaxPlanner
from daqn.planner.strategies import PlannerStrategies
from daqn.planner.value_iteration import ValueIteration

_LAZY = {
    "PlannerCollector": "daqn.planner.collector",
    "PlannerPolicy": "daqn.planner.module",
    "OptionRecorder": "daqn.planner.module",
    "record_finished_options": "daqn.planner.module",
    "OracleL0": "daqn.planner.oracle",
    "to_networkx": "daqn.planner.graph",
    "draw_graph": "daqn.planner.graph",
}

__all__ = ["EXPLORE", "FactoredModel", "OptionChoice", "PlannerStrategies", "RMaxPlanner", "ValueIteration",
           "apply_diff", "diff_applies", "diff_between", *_LAZY]


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'daqn.planner' has no attribute {name!r}")
