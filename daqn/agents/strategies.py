"""The L0's research variants as strategy objects; a preset picks each one by name.

The paper answers two questions about its L0 one way; on the grid worlds the project's recipe
(``agent=daqn``) answers them another. Each answer is one class here, so the skills call a
strategy instead of testing a switch (the planner's four are in :mod:`daqn.planner.strategies`):

- ``agent.acting``: ``epsilon_greedy`` (the paper) or ``no_repeat``, greedy over the actions tried
  least often from this observation in the option run (:mod:`daqn.envs.repeat_guard`);
- ``agent.network.head_init``: ``fresh`` (the paper: a new head from its own random init) or
  ``sibling``, a copy of the sibling option's trained head (:mod:`daqn.agents.head_init`).

:meth:`L0Strategies.named` builds them from those names; each strategy's ``name`` gives it back.

Example:
    >>> strategies = L0Strategies.named(acting="no_repeat", head_init="sibling")
    >>> strategies.acting.mask_key, strategies.head_init.name
    ('action_mask', 'sibling')
"""
from __future__ import annotations

from dataclasses import dataclass, field

from daqn.agents.head_init import sibling_option
from daqn.envs.repeat_guard import MASK_KEY, ensure_repeat_guard
from daqn.errors import choose

__all__ = ["EpsilonGreedy", "NoRepeat", "FreshHeads", "SiblingHeads", "L0Strategies", "ACTINGS", "HEAD_INITS"]


# ------------------------------------------------------------------ acting
class EpsilonGreedy:
    """The paper: the option head's greedy action, a random one with the option's epsilon."""

    name = "epsilon_greedy"
    #: the env key whose mask the greedy choice obeys (None: every action)
    mask_key = None

    def prepare(self, env) -> None:
        """Make ``env`` (a training or evaluation copy) write what this acting reads."""


class NoRepeat(EpsilonGreedy):
    """Greedy over the actions tried least often from this observation in the option run. Why: a
    greedy grid-world head can loop on a wall bump or between two cells until its option times
    out, the cause of the evaluation dips (:mod:`daqn.envs.repeat_guard`)."""

    name = "no_repeat"
    mask_key = MASK_KEY

    def prepare(self, env) -> None:
        ensure_repeat_guard(env)


# ------------------------------------------------------------------ a new option's head
class FreshHeads:
    """The paper, read literally: every option's head starts from its own random init."""

    name = "fresh"

    def start_from(self, model, option: int, joint: tuple = ()) -> int | None:
        """The option whose trained head ``option``'s new head copies (None: keep its own)."""
        return None


class SiblingHeads(FreshHeads):
    """A new option's head starts as its sibling option's trained head (the same move with
    another inventory): a second-key pickup then walks to the key from its first runs."""

    name = "sibling"

    def start_from(self, model, option: int, joint: tuple = ()) -> int | None:
        return sibling_option(model, option, joint)


ACTINGS = {c.name: c for c in (EpsilonGreedy, NoRepeat)}
HEAD_INITS = {c.name: c for c in (FreshHeads, SiblingHeads)}


@dataclass
class L0Strategies:
    """The two strategies of one learned L0 (the defaults are the paper's)."""

    acting: EpsilonGreedy = field(default_factory=EpsilonGreedy)
    head_init: FreshHeads = field(default_factory=FreshHeads)

    @classmethod
    def named(cls, acting: str = "epsilon_greedy", head_init: str = "fresh") -> "L0Strategies":
        """The strategies of the config names (``agent.acting``, ``agent.network.head_init``)."""
        return cls(choose(ACTINGS, "agent.acting", acting)(),
                   choose(HEAD_INITS, "agent.network.head_init", head_init)())
