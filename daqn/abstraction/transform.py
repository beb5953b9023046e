"""AbstractStateTransform: writes F(s) ("abstract") and p(F(s)) ("predicates") on every reset/step."""
from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite
from torchrl.envs.transforms import Transform

from daqn.abstraction.projection import checked_projection
from daqn.fast_paths import fast_set  # noqa: F401 - also imported from here by older code

__all__ = ["AbstractStateTransform"]


class AbstractStateTransform(Transform):
    """Applies a projection F to the true-state keys of each (possibly batched) state.

    The projection reads ONE unbatched true state as numpy values, so for a batched
    env (e.g. appended to a ``SerialEnv``/``ParallelEnv``) the transform loops over the
    batch. Values outside an attribute's domain raise ``ValueError`` (never clipped).

    Args:
        projection: a :class:`~daqn.abstraction.Projection` (``spec``, ``info_keys``, ``project``).
        abstract_key (NestedKey, optional): where the int64 ``[N]`` attribute vector is
            written. Defaults to ``"abstract"``.
        predicates_key (NestedKey, optional): where the bool ``[M]`` predicates are
            written. Defaults to ``"predicates"``.

    .. note:: the env must provide ``projection.info_keys`` in its tensordicts; for a
       ``GymEnv`` install ``default_info_dict_reader(list(keys), spec=...)`` (``make_env``
       and :func:`daqn.envs.factory.wrap_with_abstraction` do this).

    Examples:
        >>> from daqn.envs.factory import make_env
        >>> env = make_env("four_rooms")  # already holds an AbstractStateTransform
        >>> td = env.reset()
        >>> env.abstraction.describe(td["abstract"])  # doctest: +SKIP
        'room=0 keys_held=0'
        >>> td["predicates"].dtype
        torch.bool
    """

    def __init__(self, projection, abstract_key="abstract", predicates_key="predicates"):
        for attr in ("spec", "info_keys", "project"):
            if not hasattr(projection, attr):
                raise TypeError(f"AbstractStateTransform: projection {projection!r} has no {attr!r}")
        in_keys = list(projection.info_keys)
        super().__init__(in_keys=in_keys, out_keys=[abstract_key, predicates_key])
        self.projection = projection
        self.abstract_key = abstract_key
        self.predicates_key = predicates_key

    @property
    def spec(self):
        """The projection's :class:`AbstractionSpec`."""
        return self.projection.spec

    def _project_batch(self, td: TensorDictBase) -> TensorDictBase:
        values = {}
        for k in self.in_keys:
            v = td.get(k, None)
            if v is None:
                missing = [k for k in self.in_keys if td.get(k, None) is None]
                raise KeyError(
                    f"AbstractStateTransform: true-state keys {missing} not found in the tensordict "
                    f"(keys: {sorted(map(str, td.keys()))}). Install an info reader for "
                    f"{list(self.in_keys)} on the base env."
                )
            values[k] = v.detach().cpu().numpy()
        batch = td.batch_size
        spec = self.projection.spec
        if not batch:  # the common single-env step: no batch loop, no reshapes
            abstract, preds = checked_projection(self.projection, values)
            abstract, preds = torch.from_numpy(abstract), torch.from_numpy(preds)
        else:
            n = int(np.prod(batch))
            flat = {k: v.reshape((n,) + v.shape[len(batch):]) for k, v in values.items()}
            abstract = np.empty((n, spec.num_attributes), dtype=np.int64)
            preds = np.empty((n, spec.num_predicates), dtype=bool)
            for i in range(n):
                abstract[i], preds[i] = checked_projection(self.projection, {k: v[i] for k, v in flat.items()})
            abstract = torch.from_numpy(abstract.reshape(*batch, spec.num_attributes))
            preds = torch.from_numpy(preds.reshape(*batch, spec.num_predicates))
        device = td.device
        if device is not None and device.type != "cpu":
            abstract, preds = abstract.to(device), preds.to(device)
        fast_set(td, self.abstract_key, abstract)
        fast_set(td, self.predicates_key, preds)
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._project_batch(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._project_batch(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Offline use (e.g. on stored true states): project ``tensordict`` in place."""
        return self._project_batch(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        batch, device = observation_spec.shape, observation_spec.device
        observation_spec[self.abstract_key] = self.spec.abstract_spec(batch, device)
        observation_spec[self.predicates_key] = self.spec.predicates_spec(batch, device)
        return observation_spec
