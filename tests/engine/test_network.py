import torch

from selfsample.knn import gather, knn
from selfsample.network import FeaturePropagation, Generator, LevelSpec, SetAbstraction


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


def _joint_layer_reference(fp: FeaturePropagation, xyz_f, feat_f, xyz_c, feat_c) -> torch.Tensor:
    """The textbook layer: interpolate the coarse features, concatenate, one Linear."""
    idx = knn(xyz_f, xyz_c, 3)
    d = (gather(xyz_c, idx) - xyz_f.unsqueeze(2)).norm(dim=-1)
    w = 1.0 / (d + 1e-8)
    w = w / w.sum(dim=-1, keepdim=True)
    interp = (gather(feat_c, idx) * w.unsqueeze(-1)).sum(dim=2)
    weight = torch.cat([fp.coarse_proj.weight, fp.skip_proj.weight], dim=1)
    h = torch.nn.functional.linear(torch.cat([interp, feat_f], dim=-1), weight)
    h = fp.first_norm(h.reshape(-1, h.shape[-1])).reshape(h.shape)
    return fp.mlp(h)


def test_feature_propagation_projecting_before_interpolating_equals_the_joint_layer():
    torch.manual_seed(0)
    fp = FeaturePropagation(coarse_channels=24, skip_channels=8, widths=(16, 12)).eval()
    xyz_f, xyz_c = torch.rand(2, 200, 3), torch.rand(2, 50, 3)
    feat_f, feat_c = torch.randn(2, 200, 8), torch.randn(2, 50, 24)
    with torch.no_grad():
        ours = fp(xyz_f, feat_f, xyz_c, feat_c)
        reference = _joint_layer_reference(fp, xyz_f, feat_f, xyz_c, feat_c)
    assert torch.allclose(ours, reference, atol=1e-5)


def test_feature_propagation_from_a_level_that_kept_every_point_passes_features_through():
    torch.manual_seed(0)
    fp = FeaturePropagation(coarse_channels=24, skip_channels=3, widths=(16, 12)).eval()
    xyz = torch.rand(2, 300, 3)
    feat_c = torch.randn(2, 300, 24)
    with torch.no_grad():
        ours = fp(xyz, xyz, xyz, feat_c)
        reference = _joint_layer_reference(fp, xyz, xyz, xyz, feat_c)
    assert torch.allclose(ours, reference, atol=1e-4)


def _pair_layer_reference(sa: SetAbstraction, xyz, feat) -> torch.Tensor:
    """The textbook set abstraction: per (centre, neighbour) pair, one Linear on [rel; f_j]."""
    m = int(xyz.shape[1] * sa.spec.ratio)
    centres = xyz[:, :m]
    idx = knn(centres, xyz, sa.spec.k)
    rel = gather(xyz, idx) - centres.unsqueeze(2)
    rel = rel / rel.norm(dim=-1).mean()
    weight = torch.cat([sa.rel_proj.weight, sa.point_proj.weight], dim=1)
    h = torch.nn.functional.linear(torch.cat([rel, gather(feat, idx)], dim=-1), weight)
    h = sa.first_norm(h.reshape(-1, h.shape[-1])).reshape(h.shape)
    return sa.centre_mlp(sa.pair_mlp(h).max(dim=2).values)


def test_set_abstraction_splitting_the_pair_layer_per_point_and_per_centre_equals_the_pair_layer():
    # float64: the split subtracts two terms ~1/spacing larger than their
    # difference, so only rounding may separate it from the reference.
    torch.manual_seed(0)
    sa = SetAbstraction(LevelSpec(0.25, 8, (16, 16, 24)), in_channels=5).double().train()
    xyz, feat = torch.rand(2, 400, 3, dtype=torch.float64), torch.randn(2, 400, 5, dtype=torch.float64)
    feat.requires_grad_(True)
    _, ours, _ = sa(xyz, feat)
    ours.pow(2).sum().backward()
    ours_grads = [p.grad.clone() for p in sa.parameters()] + [feat.grad.clone()]
    sa.zero_grad()
    feat.grad = None
    reference = _pair_layer_reference(sa, xyz, feat)
    reference.pow(2).sum().backward()
    assert torch.allclose(ours, reference, atol=1e-10)
    for got, want in zip(ours_grads, [p.grad for p in sa.parameters()] + [feat.grad], strict=True):
        assert torch.allclose(got, want, atol=1e-9)


def test_a_level_after_one_that_kept_every_point_reuses_its_neighbours_and_computes_the_same():
    torch.manual_seed(0)
    net = Generator().eval()
    xyz = torch.rand(2, 600, 3)
    with torch.no_grad():
        _, _, first = net.sa[0](xyz, xyz)
        _, _, reused = net.sa[1](xyz, torch.randn(2, 600, 64), known=first)
        _, _, searched = net.sa[1](xyz, torch.randn(2, 600, 64))
    assert torch.equal(reused, searched)
    assert torch.equal(reused, first[:, :150])
