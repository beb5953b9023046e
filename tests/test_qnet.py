"""MultiHeadQNet, trunks and the TensorDictModule wrapper."""
import pytest
import torch
from tensordict import TensorDict

from daqn.agents.qnet import GridMLP, MultiHeadQNet, NatureCNN, make_q_module


def small_net(capacity=5, heads=3):
    net = MultiHeadQNet(GridMLP((6, 4, 4), hidden=(32, 16)), feature_dim=16, num_actions=3, capacity=capacity)
    net.ensure_heads(heads)
    return net


def grid_obs(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 2, (n, 6, 4, 4), generator=g, dtype=torch.uint8)


def test_nature_cnn_shapes_and_scaling():
    torch.manual_seed(0)
    cnn = NatureCNN(in_channels=4)
    frames = torch.randint(0, 256, (2, 3, 4, 84, 84), dtype=torch.uint8)
    out = cnn(frames)
    assert out.shape == (2, 3, 512) and (out >= 0).all()
    # uint8 is scaled by 1/255 inside: identical to feeding the already scaled floats
    torch.testing.assert_close(out, cnn(frames.float() / 255))
    with pytest.raises(ValueError, match=r"\[\.\.\., 4, 84, 84\]"):
        cnn(torch.zeros(2, 3, 84, 84, dtype=torch.uint8))


def test_nature_cnn_single_frames_get_a_channel_dim():
    cnn = NatureCNN(in_channels=1)
    assert cnn(torch.zeros(84, 84, dtype=torch.uint8)).shape == (512,)
    assert cnn(torch.zeros(5, 84, 84, dtype=torch.uint8)).shape == (5, 512)
    assert cnn(torch.zeros(5, 1, 84, 84, dtype=torch.uint8)).shape == (5, 512)


def test_grid_mlp_shapes_and_errors():
    mlp = GridMLP((6, 4, 4))
    assert mlp.feature_dim == 256
    assert mlp(grid_obs(7)).shape == (7, 256)
    assert mlp(grid_obs(1)[0]).shape == (256,)
    with pytest.raises(ValueError, match="expected observation"):
        mlp(torch.zeros(7, 6, 5, 5, dtype=torch.uint8))


def test_mixed_option_batch_matches_each_head_separately():
    torch.manual_seed(0)
    net = small_net()
    obs, option = grid_obs(6), torch.tensor([0, 1, 2, 2, 1, 0])
    q = net(obs, option)
    features = net.trunk(obs)
    for i in range(6):
        k = option[i]
        expected = net.head_weight[k] @ features[i] + net.head_bias[k]
        torch.testing.assert_close(q[i], expected)
    # heads really differ, so the gather matters
    assert not torch.allclose(net(obs, torch.zeros(6, dtype=torch.long)), net(obs, torch.ones(6, dtype=torch.long)))


def test_batch_of_option_k_only_trains_head_k_and_trunk():
    torch.manual_seed(0)
    net = small_net()
    net(grid_obs(8), torch.full((8,), 2)).sum().backward()
    head_grad = net.head_weight.grad.abs().sum(dim=(1, 2))
    bias_grad = net.head_bias.grad.abs().sum(dim=1)
    assert head_grad[2] > 0 and bias_grad[2] > 0
    assert (head_grad[[0, 1, 3, 4]] == 0).all() and (bias_grad[[0, 1, 3, 4]] == 0).all()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in net.trunk.parameters())


def test_sparse_head_gradient_holds_only_the_batch_heads_and_equals_the_dense_one():
    torch.manual_seed(0)
    net = small_net()
    obs, option = grid_obs(6), torch.tensor([0, 2, 2, 1, 2, 0])
    grads = []
    for sparse in (False, True):
        net.zero_grad(set_to_none=True)
        net.sparse_head_grad = sparse
        net(obs, option).square().sum().backward()
        grads.append((net.head_weight.grad, net.head_bias.grad, net.trunk.mlp[0].weight.grad.clone()))
    (dense_w, dense_b, dense_t), (sparse_w, sparse_b, sparse_t) = grads
    assert sparse_w.is_sparse and sparse_b.is_sparse and not dense_w.is_sparse
    assert set(sparse_w.coalesce().indices()[0].tolist()) == {0, 1, 2}  # 3 rows stored, not 5
    torch.testing.assert_close(sparse_w.to_dense(), dense_w)
    torch.testing.assert_close(sparse_b.to_dense(), dense_b)
    assert torch.equal(sparse_t, dense_t)


def test_head_capacity_and_index_errors():
    net = small_net(capacity=5, heads=1)
    assert net.num_heads == 1
    assert net.add_head() == 1 and net.num_heads == 2
    net.ensure_heads(5)
    net.ensure_heads(3)  # never shrinks
    assert net.num_heads == 5
    with pytest.raises(ValueError, match=r"capacity is 5.*agent\.network\.head_capacity"):
        net.ensure_heads(6)
    net = small_net(capacity=5, heads=2)
    with pytest.raises(IndexError, match="num_heads=2"):
        net(grid_obs(2), torch.tensor([0, 2]))
    with pytest.raises(IndexError, match="capacity"):
        net(grid_obs(2), torch.tensor([0, 5]))
    with pytest.raises(IndexError, match="out of range"):
        net(grid_obs(2), torch.tensor([-1, 0]))
    with pytest.raises(TypeError, match="integer"):
        net(grid_obs(2), torch.tensor([0.0, 1.0]))
    with pytest.raises(ValueError, match="batch shape"):
        net(grid_obs(2), torch.tensor([0, 1, 1]))


def test_head_count_survives_state_dict_roundtrip():
    net = small_net(capacity=5, heads=4)
    fresh = small_net(capacity=5, heads=1)
    fresh.load_state_dict(net.state_dict())
    assert fresh.num_heads == 4
    obs, option = grid_obs(3), torch.tensor([3, 1, 0])
    torch.testing.assert_close(fresh(obs, option), net(obs, option))


def test_make_q_module_reads_observation_and_option():
    q = make_q_module(GridMLP((6, 4, 4)), num_actions=5, capacity=3)
    assert q.in_keys == ["observation", "head"] and q.out_keys == ["action_value"]
    assert q.module.num_heads == 1 and q.module.capacity == 3
    td = q(TensorDict(observation=grid_obs(4), head=torch.zeros(4, dtype=torch.long), batch_size=[4]))
    assert td["action_value"].shape == (4, 5)
    with pytest.raises(ValueError, match="feature_dim"):
        make_q_module(torch.nn.Flatten(), num_actions=5)


def test_grid_mlp_takes_a_scalar_observation():
    trunk = GridMLP(())  # e.g. FrozenLake's cell index
    out = trunk(torch.tensor([3, 7, 0]))
    assert out.shape == (3, 256)
    assert not torch.equal(out[0], out[1])  # the value reaches the network
    with pytest.raises(ValueError, match="positive sizes"):
        GridMLP((6, 0))
