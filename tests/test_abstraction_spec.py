"""AbstractionSpec encode/validate/diff/apply/key and GridWorldProjection tables on fake metadata."""
import numpy as np
import pytest
import torch

from daqn.abstraction import AbstractionSpec, Attribute, GridWorldProjection


@pytest.fixture
def spec():
    return AbstractionSpec(
        [Attribute("room", 4), Attribute("sector", 3), Attribute("keys_held", 2), Attribute("key_0", 2)],
        ["near_key_0"],
    )


def test_shape_properties(spec):
    assert spec.attributes == ["room", "sector", "keys_held", "key_0"]
    assert spec.sizes == [4, 3, 2, 2]
    assert spec.num_attributes == 4 and len(spec) == 4
    assert spec.num_predicates == 1 and spec.predicate_names == ["near_key_0"]
    assert spec.num_states == 48
    assert spec.index("keys_held") == 2


def test_encode_mapping_and_sequence_agree(spec):
    a = spec.encode({"room": 3, "sector": 2, "keys_held": 1, "key_0": 1})
    b = spec.encode([3, 2, 1, 1])
    assert a.dtype == torch.int64 and a.shape == (4,)
    assert torch.equal(a, b)
    assert torch.equal(spec.encode(np.array([0, 1, 0, 0])), torch.tensor([0, 1, 0, 0]))


@pytest.mark.parametrize("bad,attr,value", [([4, 0, 0, 0], "room", 4), ([0, -1, 0, 0], "sector", -1),
                                            ([0, 0, 0, 2], "key_0", 2)])
def test_encode_out_of_domain_names_attribute_and_value(spec, bad, attr, value):
    with pytest.raises(ValueError, match=rf"'{attr}' has value {value}, outside its domain"):
        spec.encode(bad)


def test_encode_bad_names_and_lengths(spec):
    with pytest.raises(ValueError, match="unknown attribute"):
        spec.encode({"room": 0, "sector": 0, "keys_held": 0, "key_0": 0, "lives": 1})
    with pytest.raises(ValueError, match=r"missing .*\['key_0'\]"):
        spec.encode({"room": 0, "sector": 0, "keys_held": 0})
    with pytest.raises(ValueError, match="last dimension 4"):
        spec.encode([0, 0])


def test_validate_batched_and_dtype(spec):
    spec.validate(torch.tensor([[0, 0, 0, 0], [3, 2, 1, 1]]))
    with pytest.raises(ValueError, match="'room' has value 7"):
        spec.validate(torch.tensor([[0, 0, 0, 0], [7, 0, 0, 0]]), where="test")
    with pytest.raises(ValueError, match="integer"):
        spec.validate(torch.zeros(4))


def test_diff_apply_roundtrip(spec):
    s = spec.encode([0, 1, 0, 0])
    s2 = spec.encode([1, 1, 1, 1])
    d = spec.diff(s, s2)
    assert d == ((0, 0, 1), (2, 0, 1), (3, 0, 1))
    assert hash(d) == hash(spec.diff(s.numpy(), tuple(s2.tolist())))
    assert spec.apply(s, d) == spec.key(s2)
    # the same diff generalises to a state differing only in an untouched attribute
    assert spec.apply([0, 2, 0, 0], d) == (1, 2, 1, 1)
    # ... and does not apply where a "from" value differs
    assert spec.apply([1, 1, 0, 0], d) is None
    assert spec.diff(s, s) == () and spec.apply(s, ()) == spec.key(s)
    assert spec.describe_diff(d) == "room:0->1 keys_held:0->1 key_0:0->1"


def test_apply_rejects_out_of_domain_target(spec):
    with pytest.raises(ValueError, match="'room' target value 9"):
        spec.apply([0, 0, 0, 0], ((0, 0, 9),))


def test_key_accepts_tensor_numpy_tuple(spec):
    k = spec.key(torch.tensor([1, 2, 0, 1]))
    assert k == (1, 2, 0, 1) and isinstance(k[0], int)
    assert spec.key(np.array([1, 2, 0, 1])) == k == spec.key((1, 2, 0, 1))
    assert {k: 1}[spec.key([1, 2, 0, 1])] == 1
    with pytest.raises(ValueError, match="expected 4"):
        spec.key([1, 2])


def test_describe(spec):
    assert spec.describe([3, 1, 0, 1]) == "room=3 sector=1 keys_held=0 key_0=1"


def test_duplicate_and_bad_attributes():
    with pytest.raises(ValueError, match="duplicate attribute"):
        AbstractionSpec([("a", 2), ("a", 3)], [])
    with pytest.raises(ValueError, match="size must be"):
        Attribute("a", 0)


def test_torchrl_specs(spec):
    a = spec.abstract_spec((2,))
    assert a.shape == (2, 4) and a.dtype == torch.int64
    assert a.is_in(torch.tensor([[3, 2, 1, 1]] * 2))
    assert not a.is_in(torch.tensor([[4, 0, 0, 0]] * 2))
    for _ in range(20):
        spec.validate(a.rand())
    p = spec.predicates_spec()
    assert p.shape == (1,) and p.dtype == torch.bool


class FakeGrid:
    """Two 3x3 rooms; room 0 has sectors {x<=1} / {x==2}; key in room 0 at (0,0); door in room 1 at (0,1)."""

    num_rooms = 2
    keys = [(0, 0, 0)]
    doors = [(1, 0, 1)]
    num_sectors_per_room = [2, 1]
    max_sectors = 2

    def sector_cells(self, room, label):
        if room == 0:
            return [(x, y) for x in range(3) for y in range(3) if (x <= 1) == (label == 0)]
        return [(2, y) for y in range(3)]  # door at (0,1) is 2 cells away: not near


def _info(room, sector, keys_held, key, door):
    return dict(room=np.int64(room), sector=np.int64(sector), keys_held=np.int64(keys_held),
                keys_collected=np.array([key]), doors_opened=np.array([door]))


def test_gridworld_projection_sectors():
    proj = GridWorldProjection(FakeGrid())
    assert proj.spec.attributes == ["room", "sector", "keys_held", "key_0", "door_0"]
    assert proj.spec.sizes == [2, 2, 2, 2, 2]
    assert proj.spec.predicate_names == ["near_key_0", "near_unlocked_door_0", "near_locked_door_0_with_key"]
    a, p = proj(_info(0, 0, 0, False, False))
    assert a.tolist() == [0, 0, 0, 0, 0] and p.tolist() == [True, False, False]
    _, p = proj(_info(0, 1, 0, False, False))  # other sector: key not near
    assert p.tolist() == [False, False, False]
    _, p = proj(_info(0, 0, 1, True, False))  # collected: no longer near
    assert p.tolist() == [False, False, False]
    _, p = proj(_info(1, 0, 1, True, False))  # door 2 cells from the sector: not near
    assert p.tolist() == [False, False, False]
    assert set(proj.info_keys) == {"room", "sector", "keys_held", "keys_collected", "doors_opened"}


def test_gridworld_projection_rooms_only_and_adjacency():
    proj = GridWorldProjection(FakeGrid(), use_sectors=False)
    assert proj.spec.attributes == ["room", "keys_held", "key_0", "door_0"]
    _, p = proj(_info(1, -1, 1, True, False))
    assert p.tolist() == [False, False, True]  # locked door in the room, holding a key
    _, p = proj(_info(1, -1, 0, True, False))
    assert p.tolist() == [False, False, False]  # no key
    _, p = proj(_info(1, -1, 0, True, True))
    assert p.tolist() == [False, True, False]  # opened
    # predicates are a function of the abstract state alone
    assert proj.predicates([1, 0, 1, 1]).tolist() == [False, True, False]


def test_gridworld_projection_out_of_domain():
    proj = GridWorldProjection(FakeGrid())
    with pytest.raises(ValueError, match="'sector' has value -1"):
        proj(_info(0, -1, 0, False, False))
    with pytest.raises(ValueError, match="'keys_held' has value 2"):
        proj(_info(0, 0, 2, False, False))


def test_gridworld_projection_use_sectors_without_file():
    class NoSectors(FakeGrid):
        max_sectors = 0
        num_sectors_per_room = [0, 0]

    assert GridWorldProjection(NoSectors()).spec.attributes[1] == "keys_held"
    with pytest.raises(ValueError, match="no sector file"):
        GridWorldProjection(NoSectors(), use_sectors=True)


def test_gridworld_door_in_or_adjacent_to_sector_is_near():
    class DoorOnSectorEdge(FakeGrid):
        doors = [(0, 2, 2)]  # a cell of sector 1, 4-adjacent to sector 0's (1, 2)

    proj = GridWorldProjection(DoorOnSectorEdge())
    for sector in (0, 1):
        _, p = proj(_info(0, sector, 1, True, False))
        assert p.tolist() == [False, False, True]
    _, p = proj(_info(1, 0, 1, True, False))  # other room
    assert p.tolist() == [False, False, False]
