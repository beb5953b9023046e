"""The L1 abstraction: abstract state spec, projections F, and the TorchRL transforms."""
from daqn.abstraction.gridworld import GridWorldProjection
from daqn.abstraction.option_signal import OptionSignalTransform, option_signal
from daqn.abstraction.projection import Projection, checked_projection
from daqn.abstraction.spec import AbstractionSpec, Attribute, Diff
from daqn.abstraction.transform import AbstractStateTransform

__all__ = [
    "AbstractionSpec",
    "Attribute",
    "Diff",
    "Projection",
    "checked_projection",
    "GridWorldProjection",
    "AbstractStateTransform",
    "OptionSignalTransform",
    "option_signal",
]
