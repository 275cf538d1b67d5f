"""EAM pick-and-place: the place map's geometry and equivariance, the gripper switch, config checks, training, reload."""

import math
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

import lerobot_eam  # noqa: F401  (registers `eam`)
from lerobot_eam.backbones import from_name
from lerobot_eam.backbones.orientation import transform_angle_map
from lerobot_eam.envs.features import GRASP_TARGET_KEY, PLACE_TARGET_KEY, PRIMITIVE_INDEX_KEY
from lerobot_eam.envs.schedule import GRIPPER_OPEN, pick_place_action
from lerobot_eam.errors import InvalidConfigError
from lerobot_eam.policies.eam.configuration_eam import EAMConfig
from lerobot_eam.policies.eam.modeling_eam import EAMPolicy
from lerobot_eam.policies.eam.place import RegularPlaceHead, correlate, pick_kernels

IMG = "observation.images.top_home"
DEPTH = "observation.images.top_home_depth"
SIZE = 32  # 2 down-sampling levels: every property below is size-independent


def make_config(size=SIZE, depth_image=False, **kw):
    features = {IMG: PolicyFeature(FeatureType.VISUAL, (3, size, size)),
                "observation.state": PolicyFeature(FeatureType.STATE, (5,))}
    if depth_image:
        features[DEPTH] = PolicyFeature(FeatureType.VISUAL, (1, size, size))
    kw.setdefault("depth", 2)
    return EAMConfig(device="cpu", input_features=features,
                     output_features={"action": PolicyFeature(FeatureType.ACTION, (5,))}, **kw)


def pick_place_policy(**kw):
    torch.manual_seed(0)
    return EAMPolicy(make_config(pick_place=True, **kw))


def bar(img, r, c, angle, value, length=7, width=3):
    """Paint a ``length`` x ``width`` px bar centred at pixel (r, c), its long axis at map angle ``angle`` + 90 deg."""
    rr, cc = torch.meshgrid(torch.arange(img.shape[-2]).double(), torch.arange(img.shape[-1]).double(), indexing="ij")
    dx, dy = cc - c, -(rr - r)  # display frame: x right, y up
    u = math.cos(angle) * dx + math.sin(angle) * dy
    v = -math.sin(angle) * dx + math.cos(angle) * dy
    img[..., (u.abs() <= width / 2) & (v.abs() <= length / 2)] = torch.as_tensor(value, dtype=img.dtype)[:, None]


def test_kernel_turns_with_the_gripper():
    """On raw pixels the pick's kernel finds a copy of the object turned by +45 deg in the +45-deg bin from the pick angle."""
    img = torch.zeros(1, 1, SIZE, SIZE, dtype=torch.float64)
    bar(img, 8, 8, 0.0, [1.0])
    bar(img, 22, 22, math.pi / 4, [1.0])
    k = 8
    out = correlate(img, pick_kernels(img, torch.tensor([8.0]), torch.tensor([8.0]), torch.tensor([0.0]), k, 11))
    at_copy = out[0, :, 18:27, 18:27].amax(dim=(1, 2))
    assert int(at_copy.argmax()) == 2  # bin 2 = 45 deg: the gripper turned by the copy's turn
    assert int(out[0, :, 8, 8].argmax()) == 0  # the object itself: no turn


def transformed_pick(ws, pick, group, g):
    """The pick (x, y, z, yaw) of a scene transformed by the grid element ``g`` (pixels and map angle)."""
    r, c = ws.world_to_pixel(float(pick[0]), float(pick[1]))
    phi = ws.yaw_to_map_angle(float(pick[3]))
    k, f = group.element(g)
    q, _ = group.split_rotation(g)
    n = ws.height_px
    if f:  # mirror along the width axis first: negates display angles
        c, phi = n - 1 - c, -phi
    for _ in range(q % 4):  # each CCW quarter turn: (r, c) -> (n - 1 - c, r)
        r, c, phi = n - 1 - c, r, phi + math.pi / 2
    x, y = ws.pixel_to_world(r, c)
    return torch.tensor([x, y, float(pick[2]), ws.map_angle_to_yaw(phi)])


@pytest.mark.parametrize("backbone", ["C4", "C8", "D4"])
def test_pick_and_place_maps_are_exactly_equivariant_at_90_deg(backbone):
    n = 16  # the property does not depend on the size
    policy = pick_place_policy(size=n, backbone=backbone, head_init="default", place_crop_px=7).eval()
    assert_maps_equivariant(policy, backbone, pick=True)


def assert_maps_equivariant(policy, backbone, pick):
    """The place map (and with ``pick`` the pick map) of random images and picks moves exactly with every grid element."""
    n = policy.workspace.height_px
    group, ws = from_name(backbone), policy.workspace
    torch.manual_seed(1)
    images = torch.rand(2, 3, n, n)
    picks = torch.tensor([[0.41, 0.07, 0.02, 0.3], [0.58, -0.12, 0.02, -1.1]])
    with torch.no_grad():
        pick_map = policy.predict_map(images) if pick else None
        place_map, height = policy.predict_place(images, picks)
    exact = [g for g in range(1, group.order) if group.is_exact(g)]
    assert len(exact) == (7 if group.dihedral else 3)  # every quarter turn, and D4's mirrors
    for g in exact:
        moved = group.transform_image(images, g)
        moved_picks = torch.stack([transformed_pick(ws, p, group, g) for p in picks])
        with torch.no_grad():
            pairs = [(policy.predict_map(moved), pick_map)] if pick else []
            got_place, got_height = policy.predict_place(moved, moved_picks)
        for got, want in [*pairs, (got_place, place_map)]:
            want = transform_angle_map(want, group, g)  # pixels moved, bins shifted (and negated by a mirror)
            assert (got - want).abs().max() <= 1e-5 * want.abs().max(), f"{backbone} element {g}"
        assert torch.allclose(got_height, group.transform_image(height, g), atol=1e-5)


@pytest.mark.parametrize("backbone", ["C4", "C8", "D4"])
def test_regular_place_fields_are_exactly_equivariant_at_90_deg(backbone):
    """place_fields=regular: key and query keep their orientation channels, and the place map still moves exactly.

    One regular field each and one resolution level (the property depends on neither): the error is float32
    rounding of the sampling positions and features, summed over |G| times more terms than the
    scalar kernels' (in float64 it is ~5e-15).
    """
    policy = pick_place_policy(size=16, backbone=backbone, head_init="default", place_crop_px=7, depth=1,
                               place_fields="regular", base_width=1, place_feature_dim=1).eval()
    assert isinstance(policy.place_net.head, RegularPlaceHead)
    assert_maps_equivariant(policy, backbone, pick=False)


def window(x, centre, half):
    return x[0, :, centre - half : centre + half + 1, centre - half : centre + half + 1]


@pytest.mark.parametrize("backbone", ["C4", "C8", "D4"])
def test_regular_kernels_turn_their_orientation_channels_with_the_window(backbone):
    """A kernel turned by a group rotation g is the window of the regular field transformed by g (pixels and channels),
    averaged with its half turn: the channel shift goes the way the window turns (which equivariance alone cannot tell)."""
    group = from_name(backbone)
    torch.manual_seed(0)
    q = torch.randn(1, 2 * group.order, 15, 15, dtype=torch.float64)
    p = torch.tensor([7.0])
    k = pick_kernels(q, p, p, torch.tensor([0.0]), 4, 7, group)  # 4 bins: 0, 45, 90, 135 deg from the pick angle
    for b, g in ((0, (0, 0)), (2, (group.n // 4, 0))):  # no turn; a quarter turn, r^(n/4)
        turned = group.transform_regular(q, g)
        want = (window(turned, 7, 3) + window(group.transform_regular(turned, (group.n // 2, 0)), 7, 3)) / 2
        assert torch.allclose(k[0, b], want, atol=1e-12), f"{backbone} bin {b}"


def test_regular_kernels_interpolate_between_the_two_neighbouring_group_rotations():
    """C8's bins are 22.5 deg apart, its rotations 45 deg: bin 1 from a pick at 0 mixes r^0 and r^1 half and half."""
    group = from_name("C8")
    v = torch.randn(8, dtype=torch.float64)
    q = v[None, :, None, None].expand(1, 8, 31, 31).contiguous()  # constant fields: only the channels move
    k = pick_kernels(q, torch.tensor([15.0]), torch.tensor([15.0]), torch.tensor([0.0]), 8, 3, group)

    def turned(j):  # the regular action of r^j on one fibre
        return v[group.regular_permutation((j, 0))]

    for b, shifts in ((0, (0, 0, 4, 4)), (1, (0, 1, 4, 5)), (4, (2, 2, 6, 6))):
        want = sum(turned(j) for j in shifts) / 4  # (its two neighbours + their half turns) / 4
        assert torch.allclose(k[0, b, :, 1, 1], want, atol=1e-12), f"bin {b}"


def test_regular_place_fields_reload_and_train_and_are_refused_without_a_group(tmp_path):
    # C4: its free filters build fast; the head, export and reload do not depend on the group.
    policy = pick_place_policy(size=16, backbone="C4", depth=1, base_width=1, place_fields="regular", place_feature_dim=1)
    images, picks = torch.rand(2, 3, 16, 16), torch.tensor([[0.41, 0.07, 0.02, 0.3], [0.58, -0.12, 0.02, -1.1]])
    loss, _ = policy.forward({IMG: images, GRASP_TARGET_KEY: picks, PLACE_TARGET_KEY: picks.flip(0)})
    loss.backward()
    assert policy.place_net.head.fields.weight.grad.abs().sum() > 0  # the regular head is trained
    policy.eval().save_pretrained(tmp_path)
    loaded = EAMPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.place_fields == "regular"
    with torch.no_grad():
        assert torch.equal(policy.predict_place(images, picks)[0], loaded.predict_place(images, picks)[0])
    with pytest.raises(InvalidConfigError, match=r"place_fields=regular.*unet has none"):
        make_config(pick_place=True, backbone="unet", place_fields="regular")
    with pytest.raises(InvalidConfigError, match=r"place_fields must be one of"):
        make_config(pick_place=True, place_fields="vector")
    assert make_config(pick_place=True).place_fields == "scalar"  # the default: group-pooled, as before


@pytest.mark.parametrize("backbone", ["C4", "C8", "D4"])
def test_direct_place_maps_are_exactly_equivariant_at_90_deg(backbone):
    """place_fields=direct: the pick backbone's kind with the pick marker as a fourth, invariant input channel."""
    policy = pick_place_policy(size=16, backbone=backbone, head_init="default", depth=1, base_width=1,
                               place_fields="direct").eval()
    assert policy.place_net.in_channels == 4
    assert_maps_equivariant(policy, backbone, pick=False)


def test_direct_place_maps_start_flat_train_and_reload(tmp_path):
    policy = pick_place_policy(size=16, backbone="C4", depth=1, base_width=1, place_fields="direct")
    images, picks = torch.rand(2, 3, 16, 16), torch.tensor([[0.41, 0.07, 0.02, 0.3], [0.58, -0.12, 0.02, -1.1]])
    with torch.no_grad():
        start, height = policy.predict_place(images, picks)
    assert start.shape == (2, policy.config.num_angles, 16, 16) and height.shape == (2, 1, 16, 16)
    assert (start - start.mean()).abs().max() < 0.05  # the prior head init: near-flat, like the pick map
    assert torch.allclose(height, torch.full_like(height, float(height.mean())), atol=0.05)
    loss, _ = policy.forward({IMG: images, GRASP_TARGET_KEY: picks, PLACE_TARGET_KEY: picks.flip(0)})
    loss.backward()
    assert sum(float(p.grad.abs().sum()) for p in policy.place_net.parameters() if p.grad is not None) > 0
    policy.eval().save_pretrained(tmp_path)
    loaded = EAMPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.place_fields == "direct"
    with torch.no_grad():
        assert torch.equal(policy.predict_place(images, picks)[0], loaded.predict_place(images, picks)[0])


@pytest.mark.parametrize("place_fields", ["scalar", "direct"])
def test_place_map_is_conditioned_on_the_pick(place_fields):
    policy = pick_place_policy(head_init="default", place_fields=place_fields).eval()
    images = torch.rand(1, 3, SIZE, SIZE)
    a, _ = policy.predict_place(images, torch.tensor([[0.4, 0.0, 0.02, 0.0]]))
    b, _ = policy.predict_place(images, torch.tensor([[0.6, 0.1, 0.02, 0.0]]))
    assert (a - b).abs().max() > 1e-3 * a.abs().max()


PICK = torch.tensor([0.40, 0.05, 0.02, 0.1])
PLACE = torch.tensor([0.60, -0.10, 0.06, 0.4])


def stub_decoders(policy, log):
    """Replace the map decoders by fixed poses that record each call: the switch, not the maps, is under test."""
    def decode_pose(batch):
        log.append(("pick", batch[IMG].shape[0]))
        return PICK.repeat(batch[IMG].shape[0], 1)

    def decode_place(batch, picks):
        log.append(("place", picks.clone()))
        return PLACE.repeat(picks.shape[0], 1)

    policy.decode_pose, policy.decode_place = decode_pose, decode_place


def obs(gripper):
    g = torch.as_tensor(gripper, dtype=torch.float32)
    state = torch.zeros(len(g), 5)
    state[:, 4] = g
    return {IMG: torch.rand(len(g), 3, SIZE, SIZE), "observation.state": state}


def expected(schedule, step, pick, place=None):
    return torch.from_numpy(pick_place_action(schedule, step, pick.numpy(), None if place is None else place.numpy()))


def test_pick_or_place_follows_the_gripper_state():
    policy = pick_place_policy(primitives=1).eval()
    log = []
    stub_decoders(policy, log)
    s = policy.pick_place_schedule
    policy.reset()
    # First step: element 0's gripper is open (pick), element 1's holds an object (0.5: place from the TCP).
    state = obs([0.0, 0.5])
    tcp = torch.tensor([0.5, 0.0, 0.22, 0.2])
    state["observation.state"][1, :4] = tcp
    a = policy.select_action(state)
    assert torch.equal(a[0], expected(s, 0, PICK))
    assert torch.equal(a[1], expected(s, s.place_starts_at(), tcp, PLACE))  # straight to the transport
    assert torch.equal(log[1][1], tcp[None])  # the held object's pick is where the TCP holds it
    for _ in range(s.place_starts_at() - 1):  # to the end of element 0's lift; no decision in between
        policy.select_action(obs([1.0, 0.5]))
    assert len(log) == 2
    # After the lift: holding (0.55) -> the place conditioned on the pick; closed on nothing (1.0) -> a new pick.
    for gripper, kind in ((0.55, "place"), (1.0, "pick")):
        policy.reset()
        log.clear()
        for _ in range(s.place_starts_at()):
            policy.select_action(obs([0.0]))
        a = policy.select_action(obs([gripper]))
        assert [e[0] for e in log] == ["pick", kind]
        if kind == "place":
            assert torch.equal(log[1][1], PICK[None])
            assert torch.equal(a[0], expected(s, s.place_starts_at(), PICK, PLACE))
        else:
            assert torch.equal(a[0], expected(s, 0, PICK)) and a[0, 4] == GRIPPER_OPEN


def test_each_primitive_replans_and_the_episode_ends_open_above_the_result():
    policy = pick_place_policy(primitives=2).eval()
    log = []
    stub_decoders(policy, log)
    s = policy.pick_place_schedule
    policy.reset()
    for t in range(3 * s.primitive_steps):
        holding = s.place_starts_at() <= t % s.primitive_steps < s.place_starts_at() + s.transport_steps
        a = policy.select_action(obs([0.5 if holding else 0.0]))
    assert [e[0] for e in log] == ["pick", "place", "pick", "place"]  # one pick and one place per primitive
    assert torch.equal(a[0], expected(s, s.primitive_steps, PICK, PLACE))  # held: open, above the place
    assert a[0, 4] == GRIPPER_OPEN and a[0, 2] == pytest.approx(float(PLACE[2]) + s.retreat_m)


def test_place_height_is_the_surface_under_the_place_plus_the_held_object():
    policy = pick_place_policy(use_depth=True, depth_image=True).eval()
    depth = torch.full((1, 1, SIZE, SIZE), 0.04)  # e.g. the top of the cube to stack on, everywhere
    picks = torch.tensor([[0.45, 0.0, 0.02, 0.0]])
    place = policy.decode_place({IMG: torch.rand(1, 3, SIZE, SIZE), DEPTH: depth}, picks)
    assert place[0, 2] == pytest.approx(0.04 + 0.02 + policy.config.place_clearance_m)


def meta(tmp_path, features, fps=10):
    return SimpleNamespace(root=tmp_path, repo_id="me/data", fps=fps, features=features, stats={})


GRASP_FEATURES = {IMG: {}, "action": {}, GRASP_TARGET_KEY: {}}
PLACE_FEATURES = {**GRASP_FEATURES, PLACE_TARGET_KEY: {}, PRIMITIVE_INDEX_KEY: {}}


def test_mismatched_config_and_dataset_fail_naming_the_flag(tmp_path):
    with pytest.raises(ValueError, match=r"grasp dataset.*--policy\.pick_place=false"):
        EAMPolicy(make_config(pick_place=True), dataset_meta=meta(tmp_path, GRASP_FEATURES))
    with pytest.raises(ValueError, match=r"pick-and-place dataset.*--policy\.pick_place=true"):
        EAMPolicy(make_config(), dataset_meta=meta(tmp_path, PLACE_FEATURES))
    with pytest.raises(InvalidConfigError, match=r"predict_yaw=true"):
        make_config(pick_place=True, predict_yaw=False)


def write_dataset(root, picks, places, primitive_index):
    (root / "data" / "chunk-000").mkdir(parents=True)
    n = len(picks)
    pq.write_table(pa.table({"index": np.arange(n), GRASP_TARGET_KEY: list(picks), PLACE_TARGET_KEY: list(places),
                             PRIMITIVE_INDEX_KEY: list(primitive_index[:, None])}),
                   root / "data" / "chunk-000" / "file-000.parquet")


def synthetic_scenes(n, seed=0):
    """A red bar (the object) and a green bar (where it goes) at random poses; labels as the expert gives them."""
    g = np.random.default_rng(seed)
    policy_ws = make_config().workspace()
    images = torch.full((n, 3, SIZE, SIZE), 0.5)
    picks, places = [], []
    for i in range(n):
        (r0, c0), (r1, c1) = g.uniform(7, SIZE - 8, size=(2, 2))
        a0, a1 = g.uniform(0, math.pi, size=2)
        bar(images[i], r0, c0, a0, [0.9, 0.1, 0.1])
        bar(images[i], r1, c1, a1, [0.1, 0.8, 0.1])
        for out, (r, c, a, z) in ((picks, (r0, c0, a0, 0.02)), (places, (r1, c1, a1, 0.05))):
            x, y = policy_ws.pixel_to_world(r, c)
            out.append([x, y, z, policy_ws.map_angle_to_yaw(a)])
    return images, np.float32(picks), np.float32(places)


def test_training_reduces_the_place_loss_with_labels_read_by_frame_index(tmp_path):
    images, picks, places = synthetic_scenes(4)
    write_dataset(tmp_path, picks, places, np.zeros(4, dtype=np.int64))
    torch.manual_seed(0)
    policy = EAMPolicy(make_config(pick_place=True, base_width=8), dataset_meta=meta(tmp_path, PLACE_FEATURES))
    assert policy.config.primitives == 1  # read from primitive_index, saved with the config
    batch = {IMG: images, "observation.state": torch.zeros(4, 5), "index": torch.arange(4)}
    opt = torch.optim.Adam(policy.parameters(), lr=3e-3)
    policy.train()
    first = None
    for _ in range(12):
        loss, info = policy.forward(batch)
        first = first or info
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert info["place_loss"] < 0.6 * first["place_loss"], (first, info)
    assert info["pick_loss"] < first["pick_loss"]


def test_save_and_reload_gives_the_same_actions_and_grasp_checkpoints_hold_no_place_net(tmp_path):
    policy = pick_place_policy(primitives=3).eval()
    policy.save_pretrained(tmp_path)
    loaded = EAMPolicy.from_pretrained(tmp_path).eval()
    assert loaded.config.pick_place and loaded.config.primitives == 3
    torch.manual_seed(2)
    batch = obs([0.0])
    for p in (policy, loaded):
        p.reset()
    for gripper in [0.0] * policy.pick_place_schedule.place_starts_at() + [0.5] * 3:
        batch["observation.state"][0, 4] = gripper
        assert torch.equal(policy.select_action(batch), loaded.select_action(batch))
    grasp = EAMPolicy(make_config())
    assert not any(k.startswith("place_net") for k in grasp.state_dict())
    assert any(k.startswith("place_net") for k in loaded.state_dict())


@pytest.mark.parametrize("name", ["c8", "unet"])
def test_shipped_configs_train_pick_and_place_and_the_grasp_configs_do_not(name):
    import json
    from pathlib import Path

    configs = Path(__file__).resolve().parents[1] / "configs"
    for path, pick_place in ((f"train_eam_{name}_pick_place.json", True), (f"train_eam_{name}.json", False)):
        policy = json.loads((configs / path).read_text())["policy"]
        assert policy.get("pick_place", False) is pick_place
        assert make_config(**{k: v for k, v in policy.items() if k not in ("type", "device")}).pick_place is pick_place


def test_saving_a_pick_and_place_training_whose_yaws_have_not_fitted_warns_with_the_fix(tmp_path, caplog):
    # A training's last batches decode yaws far from their labels: the angle maps have not fitted
    # the demonstrations (from some seeds the place yaw stays on such a plateau), and its places
    # would miss the env's 10-deg tolerance. Each map is judged on the yaw errors lerobot-train logs;
    # the warning names the fix and loses nothing.
    policy = pick_place_policy(size=16, depth=1, base_width=2, place_fields="direct", decode_smoothing_px=0.0)
    images = torch.rand(2, 3, 16, 16)
    picks = torch.tensor([[0.41, 0.07, 0.02, 0.3], [0.58, -0.12, 0.02, -1.1]])
    with torch.no_grad():  # place labels the place map already decodes: fitted
        places = policy.eval().decode_place({IMG: images}, picks)
    batches = [{IMG: images, GRASP_TARGET_KEY: picks, PLACE_TARGET_KEY: places}]
    turned = places.clone()
    turned[:, 3] += math.radians(30.0)  # every place label 30 deg from what the place map decodes
    batches.append({**batches[0], PLACE_TARGET_KEY: turned})
    policy.train()
    for n, batch in enumerate(batches):
        with torch.no_grad():
            _, info = policy.forward(batch)
        caplog.clear()
        with caplog.at_level("WARNING", logger="lerobot_eam"):
            policy.save_pretrained(tmp_path / str(n))
        means = policy.warn_if_yaw_unfitted()
        warned = {m for m in ("pick", "place") if any(f"{m} yaw error" in r.getMessage() for r in caplog.records)}
        assert warned == {m for m, v in means.items() if v > 5.0}
        assert all("another --seed" in r.getMessage() for r in caplog.records if "yaw error" in r.getMessage())
        if n == 0:
            assert means == {"pick": pytest.approx(info["pick_yaw_error_deg"]), "place": pytest.approx(info["place_yaw_error_deg"])}
            assert "place" not in warned  # fitted
    assert "place" in warned  # the mean over both batches is ~15 deg
    assert EAMPolicy.from_pretrained(tmp_path / "1") is not None
