import torch

from selfsample.network import Generator


def test_generator_maps_a_batch_of_subsets_to_offsets_of_the_same_shape():
    net = Generator()
    out = net(torch.rand(2, 500, 3) * 2 - 1)
    assert out.shape == (2, 500, 3)


def test_generator_starts_near_zero_offsets_so_outputs_copy_the_source():
    torch.manual_seed(0)
    net = Generator().eval()
    with torch.no_grad():
        out = net(torch.rand(2, 800, 3) * 2 - 1)
    assert out.abs().max() < 0.05


def test_generator_runs_on_tiny_subsets_with_fewer_points_than_neighbours():
    net = Generator().eval()
    with torch.no_grad():
        out = net(torch.rand(1, 20, 3))
    assert out.shape == (1, 20, 3)
    assert torch.isfinite(out).all()


def test_every_parameter_gets_a_gradient():
    net = Generator()
    net(torch.rand(2, 300, 3)).pow(2).sum().backward()
    # The last layer starts near zero, so upstream gradients are small but
    # must exist: nothing is detached by mistake.
    assert all(p.grad is not None for p in net.parameters())
