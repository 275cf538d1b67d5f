"""Specifications of the group-equivariant layers and the EAM backbones (lerobot_eam.backbones)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F
from torch import nn

from lerobot_eam.backbones import (
    BlurPool2d,
    EquivariantModule,
    FieldMaxPool2d,
    FieldReLU,
    FieldUpsample,
    Group,
    GroupBatchNorm,
    GroupConv,
    GroupPool,
    LiftingConv,
    LowPass2d,
    SiLULowPass,
    binomial_kernel,
    count_parameters,
    describe_backbone,
    export_module,
    from_name,
    group_filter_basis,
    make_backbone,
    steerable_basis,
)
from lerobot_eam.backbones.equivariance import (
    analytic_image,
    disk_mask,
    mean_rotation_error,
    rotate_bilinear,
    rotation_error,
)

TOL = 1e-5  # max abs error relative to the output's max abs value (float32)
EXACT_GROUPS = ["C2", "D2", "C4", "D4", "C8"]  # checked on their 90-degree rotations and mirrors
ALL_GROUPS = ["C1", "C2", "C3", "C4", "C6", "C8", "D1", "D2", "D4", "D8"]
BACKBONES = ["unet", "C2", "D2", "C4", "D4", "C8"]


def rel_err(a: torch.Tensor, b: torch.Tensor) -> float:
    return ((a - b).abs().max() / b.abs().max().clamp(min=1e-12)).item()


def exact_elements(group: Group) -> list[int]:
    return [i for i in range(group.order) if group.is_exact(i)]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# ---------------------------------------------------------------------------------------------
# groups
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ALL_GROUPS)
def test_group_axioms_and_cayley_table(name):
    g = from_name(name)
    els = g.elements
    assert len(els) == g.order == g.n * (2 if name.startswith("D") else 1)
    e = (0, 0)
    for a in els:
        assert g.compose(a, e) == a == g.compose(e, a)
        assert g.compose(a, g.inverse(a)) == e == g.compose(g.inverse(a), a)
        for b in els:
            for c in els:
                assert g.compose(g.compose(a, b), c) == g.compose(a, g.compose(b, c))
    table = g.cayley_table
    for row in list(table) + list(table.T):  # Latin square: every row/column is a permutation
        assert sorted(row.tolist()) == list(range(g.order))
    # regular permutations compose like the group: rho(a) rho(b) = rho(ab)
    v = torch.arange(g.order)
    for i, a in enumerate(els):
        for j, b in enumerate(els):
            ab = g.index(g.compose(a, b))
            assert torch.equal(v[g.regular_permutation(j)][g.regular_permutation(i)], v[g.regular_permutation(ab)])


def test_dihedral_composition_rule():
    g = from_name("D4")
    r, s = (1, 0), (0, 1)
    assert g.compose(s, g.compose(r, s)) == g.inverse(r)  # s r s = r^-1
    assert g.compose(r, s) == (1, 1)
    assert g.compose(s, r) == (3, 1)


def test_image_action_conventions():
    x = torch.randn(2, 3, 6, 6)
    d4 = from_name("D4")
    assert torch.equal(d4.transform_image(x, (1, 0)), torch.rot90(x, 1, dims=(-2, -1)))  # r: counter-clockwise
    assert torch.equal(d4.transform_image(x, (0, 1)), torch.flip(x, dims=(-1,)))  # s: mirror along the width axis
    assert torch.equal(from_name("C2").transform_image(x, 1), torch.rot90(x, 2, dims=(-2, -1)))
    assert torch.equal(from_name("C8").transform_image(x, 2), torch.rot90(x, 1, dims=(-2, -1)))
    with pytest.raises(ValueError, match="not a grid operation"):
        from_name("C8").transform_image(x, 1)


@pytest.mark.parametrize("name", ["C2", "D2", "C4", "D4", "C8", "D8"])
def test_image_and_regular_actions_are_homomorphisms(name):
    g = from_name(name)
    x = torch.randn(1, 3, 8, 8)
    y = torch.randn(1, 2 * g.order, 8, 8)
    for i in exact_elements(g):
        for j in exact_elements(g):
            ij = g.index(g.compose(g.element(i), g.element(j)))
            assert torch.equal(g.transform_image(g.transform_image(x, j), i), g.transform_image(x, ij))
            assert torch.equal(g.transform_regular(g.transform_regular(y, j), i), g.transform_regular(y, ij))


@pytest.mark.parametrize("bad", ["C5x", "C0", "D33", "SO2", "", "4C", "O(2)"])
def test_unknown_group_names_raise(bad):
    with pytest.raises(ValueError, match="group"):
        from_name(bad)


def test_group_names_parse():
    assert from_name("c8") == Group(8) and from_name("D4") == Group(4, dihedral=True)
    assert Group.from_name("D4").order == 8 and from_name("C8").name == "C8"


# ---------------------------------------------------------------------------------------------
# steerable basis
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("k", [3, 5])
def test_steerable_basis_rotates_like_rot90_and_flip(k):
    b = steerable_basis(k)
    assert b.shape[1:] == (k, k) and torch.allclose(b.flatten(1).norm(dim=1), torch.ones(len(b), dtype=b.dtype))
    # direction convention: positive angles are counter-clockwise like torch.rot90(k=1)
    assert torch.allclose(steerable_basis(k, math.pi / 2), torch.rot90(b, 1, dims=(-2, -1)), atol=1e-12)
    assert torch.allclose(steerable_basis(k, 0.0, mirror=True), torch.flip(b, dims=(-1,)), atol=1e-12)
    # 45 + 45 = 90 degrees: analytic rotations compose
    assert torch.allclose(steerable_basis(k, math.pi / 4 + math.pi / 4), torch.rot90(b, 1, dims=(-2, -1)), atol=1e-12)
    # it is a genuine 45-degree rotation, not the identity
    assert (steerable_basis(k, math.pi / 4) - b).abs().max() > 0.1


def test_c8_filter_basis_quarter_turns_are_exact_rot90():
    fb = group_filter_basis(from_name("C8"), 3)
    for kk in range(8):
        assert torch.equal(fb[(kk + 2) % 8], torch.rot90(fb[kk], 1, dims=(-2, -1)))


# ---------------------------------------------------------------------------------------------
# layers: f(g x) == g f(x) for 90-degree rotations and mirrors
# ---------------------------------------------------------------------------------------------
def _check_equivariant(f, g: Group, x: torch.Tensor, in_regular: bool, out_regular: bool) -> None:
    act_in = g.transform_regular if in_regular else g.transform_image
    act_out = g.transform_regular if out_regular else g.transform_image
    y = f(x)
    for i in exact_elements(g):
        err = rel_err(f(act_in(x, i)), act_out(y, i))
        assert err <= TOL, f"{g.name} element {g.element(i)}: relative error {err:.2e}"


@pytest.mark.parametrize("name", EXACT_GROUPS)
@pytest.mark.parametrize("k", [3, 5])
def test_lifting_conv_equivariant(name, k):
    g = from_name(name)
    layer = LiftingConv(3, 3, g, k, bias=True)
    nn.init.normal_(layer.bias)
    _check_equivariant(layer, g, torch.randn(2, 3, 16, 16), in_regular=False, out_regular=True)


@pytest.mark.parametrize("name", EXACT_GROUPS)
@pytest.mark.parametrize("k", [3, 5])
def test_group_conv_equivariant(name, k):
    g = from_name(name)
    layer = GroupConv(2, 3, g, k, bias=True)
    nn.init.normal_(layer.bias)
    _check_equivariant(layer, g, torch.randn(2, 2 * g.order, 16, 16), in_regular=True, out_regular=True)


def test_group_conv_is_not_trivially_equivariant():
    # Control: the spatial transform alone (without the group-axis permutation) must NOT commute,
    # otherwise the check above would pass for a wrong layer too.
    g = from_name("C4")
    layer = GroupConv(2, 2, g)
    x = torch.randn(1, 2 * g.order, 12, 12)
    assert rel_err(layer(g.transform_image(x, 1)), g.transform_image(layer(x), 1)) > 0.1


@pytest.mark.parametrize("name", EXACT_GROUPS)
@pytest.mark.parametrize("mode", ["max", "mean"])
def test_group_pool_invariant_fields_move_spatially_only(name, mode):
    g = from_name(name)
    _check_equivariant(GroupPool(g, mode), g, torch.randn(2, 3 * g.order, 8, 8), in_regular=True, out_regular=False)


@pytest.mark.parametrize("name", EXACT_GROUPS)
@pytest.mark.parametrize("train", [True, False])
def test_group_batchnorm_equivariant(name, train):
    g = from_name(name)
    bn = GroupBatchNorm(3, g)
    with torch.no_grad():
        bn.bn.weight.uniform_(0.5, 2.0)
        bn.bn.bias.normal_()
    bn.train()
    for _ in range(2):  # non-trivial running statistics for eval mode
        bn(torch.randn(4, 3 * g.order, 8, 8) * 3 + 1)
    bn.train(train)
    _check_equivariant(bn, g, torch.randn(4, 3 * g.order, 8, 8), in_regular=True, out_regular=True)


def test_group_batchnorm_shares_statistics_across_group_axis():
    g = from_name("C4")
    bn = GroupBatchNorm(2, g).train()
    x = torch.randn(8, 8, 4, 4)
    x[:, 1] += 5.0  # shift a single group channel of field 0
    y = bn(x).view(8, 2, 4, 4, 4)
    # per-field normalisation: field 0 as a whole is zero-mean, its channel 1 alone is not
    assert abs(y[:, 0].mean().item()) < 1e-5 and y[:, 0, 1].mean().item() > 0.5


@pytest.mark.parametrize("name", ["C4", "D4", "C8"])
def test_pointwise_and_resampling_layers_equivariant(name):
    g = from_name(name)
    x = torch.randn(2, 2 * g.order, 16, 16)
    for f in [FieldReLU(), FieldMaxPool2d(), FieldUpsample("bilinear"), FieldUpsample("nearest")]:
        _check_equivariant(f, g, x, in_regular=True, out_regular=True)


@pytest.mark.parametrize("name", ["C4", "D4", "C8", "C16"])
@pytest.mark.parametrize("padding_mode", ["zeros", "reflect", "circular"])
def test_antialiasing_layers_exactly_equivariant(name, padding_mode):
    g = from_name(name)
    x = torch.randn(2, 2 * g.order, 16, 16)
    for f in [BlurPool2d(4, padding_mode), BlurPool2d(6, padding_mode), LowPass2d(3, padding_mode),
              LowPass2d(5, padding_mode), SiLULowPass(3, padding_mode)]:
        _check_equivariant(f, g, x, in_regular=True, out_regular=True)


def test_blurpool_halves_the_size_and_removes_the_nyquist_frequency():
    # A checkerboard is pure Nyquist: a 2x2 max pool turns it into a flat 1, the anti-aliased pool
    # into the flat mean 0 (away from the zero-padded border), i.e. it does not alias it into DC.
    checker = (torch.arange(16)[:, None] + torch.arange(16)[None, :]) % 2 * 2.0 - 1.0
    x = checker.expand(1, 1, 16, 16)
    y = BlurPool2d()(x)
    assert y.shape == (1, 1, 8, 8)
    assert y[..., 1:-1, 1:-1].abs().max() < 1e-6
    assert torch.equal(FieldMaxPool2d()(x), torch.ones(1, 1, 8, 8))
    # a constant passes unchanged (normalised kernel), as does it through the same-size low-pass
    ones = torch.ones(1, 2, 16, 16)
    assert torch.allclose(BlurPool2d(4, "reflect")(ones), torch.ones(1, 2, 8, 8))
    assert torch.allclose(LowPass2d(3, "replicate")(ones), ones)
    assert torch.allclose(binomial_kernel(4), torch.tensor([1.0, 3.0, 3.0, 1.0]) / 8)


def test_antialiasing_layers_refuse_bad_sizes_and_taps():
    with pytest.raises(ValueError, match="even H and W"):
        BlurPool2d()(torch.randn(1, 1, 9, 9))
    with pytest.raises(ValueError, match="even number of taps"):
        BlurPool2d(3)
    with pytest.raises(ValueError, match="odd number of taps"):
        LowPass2d(4)
    with pytest.raises(ValueError, match="antialias"):
        make_backbone("C8", antialias="yes")


@pytest.mark.parametrize("name,antialias", [("C4", True), ("D4", True), ("C8", True), ("C16", True), ("C8", False)])
def test_default_depth_backbone_exact_under_rot90_and_mirrors_and_exports_exactly(name, antialias):
    g = from_name(name)
    net = make_backbone(name, antialias=antialias)  # default depth 3
    _train_steps(net, 1, size=16)  # non-trivial BN statistics
    x = torch.randn(2, 3, 16, 16)
    net.train()
    with torch.no_grad():
        _check_equivariant(net, g, x, in_regular=False, out_regular=False)
    net.eval()
    with torch.no_grad():
        _check_equivariant(net, g, x, in_regular=False, out_regular=False)
        assert rel_err(net.export()(x), net(x)) <= TOL


def test_maxpool_2x2_exactly_rot90_equivariant_on_even_grid_only():
    x = torch.randn(2, 3, 10, 10)
    pool = FieldMaxPool2d()
    for q in range(4):
        assert torch.equal(pool(torch.rot90(x, q, (-2, -1))), torch.rot90(pool(x), q, (-2, -1)))
    # the reason odd sizes are refused: the 2x2 tiling is not symmetric there
    xo = torch.randn(1, 1, 9, 9)
    assert not torch.equal(F.max_pool2d(torch.rot90(xo, 1, (-2, -1)), 2), torch.rot90(F.max_pool2d(xo, 2), 1, (-2, -1)))
    with pytest.raises(ValueError, match="even"):
        pool(xo)


@pytest.mark.parametrize("k", [4, 0, -3])
def test_even_or_bad_kernel_sizes_refused(k):
    with pytest.raises(ValueError, match="odd"):
        GroupConv(2, 2, from_name("C4"), k)


def test_free_filters_refused_for_45_degree_groups():
    with pytest.raises(ValueError, match="steerable"):
        LiftingConv(3, 2, from_name("C8"), basis="free")


def test_layer_rejects_wrong_channel_count():
    with pytest.raises(ValueError, match=r"\(B, 8, H, W\)"):
        GroupConv(2, 2, from_name("C4"))(torch.randn(1, 6, 8, 8))


# ---------------------------------------------------------------------------------------------
# layer export
# ---------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["C4", "D4", "C8"])
def test_layer_exports_match(name):
    g = from_name(name)
    lift, conv, bn, pool = LiftingConv(3, 2, g, 5), GroupConv(2, 3, g), GroupBatchNorm(3, g), GroupPool(g)
    bn.train()
    bn(torch.randn(4, 3 * g.order, 8, 8) * 2 + 1)
    bn.eval()
    x = torch.randn(2, 3, 12, 12)
    h = lift(x)
    for layer, inp in [(lift, x), (conv, h), (bn, conv(h)), (pool, conv(h))]:
        exported = layer.export()
        assert not isinstance(exported, EquivariantModule) and not exported.training
        assert rel_err(exported(inp), layer(inp)) <= TOL
    assert isinstance(lift.export(), nn.Conv2d) and isinstance(bn.export(), nn.BatchNorm2d)
    assert lift.export().weight.shape == (2 * g.order, 3, 5, 5)
    assert conv.export().weight.shape == (3 * g.order, 2 * g.order, 3, 3)


# ---------------------------------------------------------------------------------------------
# backbones
# ---------------------------------------------------------------------------------------------
def _train_steps(net: nn.Module, steps: int = 3, size: int = 16) -> None:
    """``steps`` Adam steps on random ``size``-px images: non-trivial weights and BN statistics (the
    equivariance checked after it does not depend on the image size)."""
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    net.train()
    gen = torch.Generator().manual_seed(1)
    for _ in range(steps):
        x = torch.randn(4, 3, size, size, generator=gen)
        target = torch.rand(4, 1, size, size, generator=gen)
        loss = F.mse_loss(net(x), target)
        opt.zero_grad()
        loss.backward()
        opt.step()


@pytest.mark.parametrize("name", ["C2", "D2", "C4", "D4", "C8"])
@pytest.mark.parametrize("trained", [False, True])
def test_backbone_end_to_end_equivariant(name, trained):
    g = from_name(name)
    net = make_backbone(name, depth=2)
    if trained:
        _train_steps(net)
        before = [p.detach().clone() for p in net.parameters()]
        _train_steps(net, 1)
        assert any(not torch.equal(a, b) for a, b in zip(before, net.parameters(), strict=True))
    x = torch.randn(2, 3, 16, 16)
    for mode in [True, False]:  # BN on batch statistics, then on running statistics
        net.train(mode)
        with torch.no_grad():
            _check_equivariant(net, g, x, in_regular=False, out_regular=False)


@pytest.mark.parametrize("padding_mode", ["reflect", "replicate", "circular"])
@pytest.mark.parametrize("name", ["D4", "C8"])
def test_non_zero_padding_keeps_equivariance_and_exports(name, padding_mode):
    g = from_name(name)
    net = make_backbone(name, depth=2, padding_mode=padding_mode)
    _train_steps(net)
    net.eval()
    x = torch.randn(2, 3, 16, 16)
    with torch.no_grad():
        _check_equivariant(net, g, x, in_regular=False, out_regular=False)
        assert rel_err(net.export()(x), net(x)) <= TOL


@pytest.mark.parametrize("name", ["unet", "D4", "C8"])
def test_only_zero_padding_lets_the_network_see_the_image_border(name):
    # An empty (uniform) table: with zero padding the border is an edge the network can locate
    # itself by (absolute position); with reflect padding every pixel looks the same.
    torch.manual_seed(0)
    x = torch.full((1, 3, 64, 64), 0.6)
    with torch.no_grad():
        zeros = make_backbone(name).eval()(x)
        reflect = make_backbone(name, padding_mode="reflect").eval()(x)
    def spread(y):  # relative to the map's scale
        return float(y.max() - y.min()) / (float(y.abs().mean()) + 1.0)

    assert spread(zeros) > 1e-4  # even at random init
    assert spread(reflect) <= 2e-6  # float round-off only


def test_unknown_padding_mode_is_refused():
    with pytest.raises(ValueError, match="padding_mode must be one of"):
        make_backbone("D4", padding_mode="mirror")


def test_plain_unet_is_not_equivariant():
    # Control for the test above: the plain UNet does not commute with rot90.
    net = make_backbone("unet", depth=2).eval()
    x = torch.randn(2, 3, 16, 16)
    with torch.no_grad():
        assert rel_err(net(torch.rot90(x, 1, (-2, -1))), torch.rot90(net(x), 1, (-2, -1))) > 1e-2


@pytest.mark.parametrize("name", BACKBONES)
def test_export_matches_eval_module(name):
    net = make_backbone(name, depth=2, kernel_size=5 if name == "D2" else 3)
    _train_steps(net)  # non-trivial weights and BN statistics
    net.eval()
    exported = net.export()
    assert exported is not net and not exported.training
    assert not any(isinstance(m, EquivariantModule) for m in exported.modules())
    if name != "unet":
        assert any(isinstance(m, EquivariantModule) for m in net.modules())  # original untouched
    x = torch.randn(2, 3, 16, 16)
    with torch.no_grad():
        assert rel_err(exported(x), net(x)) <= TOL
    assert rel_err(export_module(net)(x), net(x)) <= TOL


@pytest.mark.parametrize("name", BACKBONES)
@pytest.mark.parametrize("hw", [(32, 32), (64, 64), (32, 64)])
def test_output_is_one_logit_map_of_input_size(name, hw):
    net = make_backbone(name, depth=3).eval()
    with torch.no_grad():
        y = net(torch.rand(2, 3, *hw))
    assert y.shape == (2, 1, *hw) and torch.isfinite(y).all()


def test_input_errors_are_clear():
    net = make_backbone("C4", depth=3)
    with pytest.raises(ValueError, match=r"divisible by 2\*\*3 = 8, got H=36, W=64"):
        net(torch.randn(1, 3, 36, 64))
    with pytest.raises(ValueError, match=r"divisible by 2\*\*3 = 8, got H=64, W=60"):
        net(torch.randn(1, 3, 64, 60))
    with pytest.raises(ValueError, match="expects 3 input channels, got 4"):
        net(torch.randn(1, 4, 64, 64))
    with pytest.raises(ValueError, match=r"4-D \(B, C, H, W\) tensor, got shape \(3, 64, 64\)"):
        net(torch.randn(3, 64, 64))
    with pytest.raises(ValueError, match="unknown backbone 'C5x'"):
        make_backbone("C5x")
    with pytest.raises(ValueError, match="odd"):
        make_backbone("unet", kernel_size=4)
    with pytest.raises(TypeError):
        make_backbone("unet", widht=3)


def test_in_channels_respected():
    net = make_backbone("D4", in_channels=4, depth=2)
    assert net(torch.randn(1, 4, 16, 16)).shape == (1, 1, 16, 16)


def test_default_widths_give_equal_first_level_channels():
    for name in ["unet", "C2", "D2", "C4", "D4", "C8"]:
        info = describe_backbone(name)
        assert info["channels"] == [16, 32, 64, 128], (name, info)
        assert info["depth"] == 3 and info["kernel_size"] == 3
    assert describe_backbone("C8")["base_width"] == 2 and describe_backbone("C4")["base_width"] == 4
    assert describe_backbone("unet")["num_parameters"] == pytest.approx(0.49e6, rel=0.02)


@pytest.mark.parametrize("name", ["C2", "C4", "D2", "D4"])
def test_group_cnn_has_about_order_times_fewer_parameters(name):
    g = from_name(name)
    plain = make_backbone("unet")
    gnet = make_backbone(name)
    assert gnet.channels == plain.channels
    ratio = plain.num_parameters / gnet.num_parameters
    assert 0.95 * g.order <= ratio <= 1.05 * g.order, ratio
    # the export runs at the plain network's size
    assert count_parameters(gnet.export()) == pytest.approx(plain.num_parameters, rel=0.01)


def test_c8_steerable_basis_has_even_fewer_parameters():
    plain, c8 = make_backbone("unet"), make_backbone("C8")
    # 6 ring/harmonic coefficients instead of 9 taps per 3x3 filter
    assert plain.num_parameters / c8.num_parameters == pytest.approx(8 * 9 / 6, rel=0.05)


# ---------------------------------------------------------------------------------------------
# C8: exact at 90 degrees, approximately equivariant at 45 degrees
# ---------------------------------------------------------------------------------------------
def test_rotation_helpers_agree():
    # the analytic and the interpolated rotations of the input turn the same way
    x0, x1 = analytic_image(1, 64, 0, 0.0), analytic_image(1, 64, 0, math.pi / 4)
    m = disk_mask(64, 26.0)
    assert ((rotate_bilinear(x0, math.pi / 4) - x1)[..., m].norm() / x1[..., m].norm()) < 0.05
    assert torch.allclose(analytic_image(1, 64, 0, math.pi / 2), torch.rot90(x0, 1, (-2, -1)), atol=1e-5)


def test_c8_backbone_exact_at_90_degrees():
    net = make_backbone("C8")  # default depth 3
    _train_steps(net)
    g = from_name("C8")
    x = torch.randn(2, 3, 32, 32)
    for mode in [True, False]:
        net.train(mode)
        with torch.no_grad():
            _check_equivariant(net, g, x, in_regular=False, out_regular=False)


def test_c8_layers_nearly_equivariant_at_45_degrees():
    """Full-resolution C8 stack (lift, ReLU, group conv, group pool) vs plain convs with the same channels."""
    g = from_name("C8")

    def c8_stack():
        return nn.Sequential(LiftingConv(3, 2, g), FieldReLU(), GroupConv(2, 2, g), GroupPool(g), nn.Conv2d(2, 1, 1))

    def plain_stack():
        return nn.Sequential(
            nn.Conv2d(3, 16, 3, padding=1), nn.ReLU(), nn.Conv2d(16, 16, 3, padding=1), nn.Conv2d(16, 1, 1)
        )

    c8, plain = mean_rotation_error(c8_stack, seeds=4), mean_rotation_error(plain_stack, seeds=4)
    assert c8 < 0.1 and c8 < 0.25 * plain, (c8, plain)


@pytest.mark.slow
def test_c8_backbone_more_equivariant_at_45_degrees_than_plain_unet():
    """Depth-2 backbones at init with the same channels: C8 well below the plain UNet at 45 degrees."""
    c8 = mean_rotation_error(lambda: make_backbone("C8", depth=2))
    plain = mean_rotation_error(lambda: make_backbone("unet", depth=2))
    assert c8 < 0.6 * plain, (c8, plain)
    # at 90 degrees the same measurement is at the resampling floor for C8 only
    torch.manual_seed(0)
    assert rotation_error(make_backbone("C8", depth=2), math.pi / 2, 0) < 1e-3


@pytest.mark.slow
def test_antialiased_c8_at_default_depth_is_near_the_45_degree_target():
    """At the default depth 3, C8 with ``antialias=True`` errs at 45 degrees at most 0.33x as much as the max-pool plain UNet.

    Without anti-aliasing the resolution changes alias (2x2 max pool, ReLU harmonics on the 8x8
    bottleneck) and C8 is barely better than the plain UNet (4 seeds here to stay fast).
    """
    c8 = mean_rotation_error(lambda: make_backbone("C8", antialias=True), seeds=4)
    plain_maxpool = mean_rotation_error(lambda: make_backbone("unet", antialias=False), seeds=4)
    assert c8 <= 0.33 * plain_maxpool, (c8, plain_maxpool)


def test_layers_accept_non_contiguous_inputs():
    g = from_name("D4")
    x = torch.randn(2, 2 * g.order, 8, 8).transpose(-1, -2)
    assert not x.is_contiguous()
    for layer in [GroupPool(g), GroupBatchNorm(2, g), GroupConv(2, 1, g)]:
        assert torch.allclose(layer(x), layer(x.contiguous()))
    assert torch.equal(g.transform_regular(x, 3), g.transform_regular(x.contiguous(), 3))


@pytest.mark.parametrize("name", ["unet", "D4", "C8"])
def test_init_head_gives_a_flat_map_and_keeps_equivariance(name):
    torch.manual_seed(0)
    net = make_backbone(name, depth=2)
    net.init_head(bias=-1.4)
    x = torch.rand(2, 3, 32, 32)
    with torch.no_grad():
        y = net(x)
    assert (y + 1.4).abs().max() < 0.05  # flat at the bias, whatever the image
    assert y.std() > 0  # but not constant: the map still depends on the image, so gradients flow
    if name != "unet":
        # The image-dependent part still rotates with the image (bias zeroed: subtracting it from
        # a 1e-3 signal on a 1.4 offset would cost float32 its precision).
        net.head_conv.bias.data.zero_()
        net.eval()
        with torch.no_grad():
            _check_equivariant(net, from_name(name), x, in_regular=False, out_regular=False)


@pytest.mark.parametrize("bias,std,match", [(float("nan"), 1e-3, "finite"), (0.0, -1.0, "weight_std")])
def test_init_head_rejects_bad_values(bias, std, match):
    with pytest.raises(ValueError, match=match):
        make_backbone("unet", depth=2).init_head(bias, std)
