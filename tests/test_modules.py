"""Hierarchical actor, refinement, critics and loss: flat-SAC equivalence, gradient isolation, entropy."""
import copy

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from sms.modules import (
    ENCODERS,
    EXCITATION_KEY,
    GROUP_ACTION_KEY,
    UNIT_ACTION_KEY,
    ActionRefinement,
    EncoderConfig,
    make_agent,
)
from sms.config import ModelConfig, with_overrides
from sms.modules.critic import CRITICS
from sms.modules.encoders import ACTIVATIONS, LAYOUTS
from sms.modules.reference import flat_sac_reference

N, K, B = 10, 4, 8
#: small networks of the reference layout (the other layouts: layout_agent), as dotted model.* overrides
SMALL = {"actor.hidden_sizes": [], "critic.hidden_sizes": [16], "actor.trunk_size": 16, "actor.trunk_layers": 1,
         "encoder.hidden_sizes": [8], "encoder.out_features": 8, "encoder.layout": "per_sense", "critic.name": "twin_q",
         "actor.init_alpha": 1.0}


def model(overrides=None):
    """``ModelConfig`` with SMALL and then ``overrides`` (dotted keys, as Hydra's) applied."""
    return with_overrides(ModelConfig(), {**SMALL, **(overrides or {})})


def obs_spec(n=N, batch=()):
    return Composite(
        observation=Composite(joint_pos=Unbounded((*batch, 5)), muscle_length=Unbounded((*batch, n)),
                              touch=Unbounded((*batch, 2, 3)), shape=batch),
        shape=batch,
    )


def state_spec(batch=()):
    return Composite(state=Composite(com=Unbounded((*batch, 3)), shape=batch), shape=batch)


def group_index(n=N, k=K):
    return torch.arange(n) % k


def batch_for(agent_spec, n=N, b=B, state=None):
    data = agent_spec.rand((b,))
    nxt = agent_spec.rand((b,))
    if state is not None:
        data.update(state.rand((b,)))
        nxt.update(state.rand((b,)))
    data["action"] = TensorDict(excitation=torch.rand(b, n), batch_size=[b])
    nxt.update({"reward": torch.randn(b, 1), "done": torch.zeros(b, 1, dtype=torch.bool),
                "terminated": torch.zeros(b, 1, dtype=torch.bool)})
    data["next"] = nxt
    return data


def agent_for(k=K, amplitude=0.0, **cfg):
    """The SMALL agent with ``cfg`` (names of ``model.actor``: init_alpha=0.3, refinement_max=0.8, ...)."""
    torch.manual_seed(0)
    agent = make_agent(obs_spec(), N, group_index(N, k), model({f"actor.{n}": v for n, v in cfg.items()}))
    agent.set_refinement_amplitude(amplitude)
    return agent


# ---------------------------------------------------------------- encoders and sizing
@pytest.mark.parametrize("name", ENCODERS.names())
@pytest.mark.parametrize("shape", [(7,), (2, 3)])
def test_every_encoder_builds_from_a_shape(name, shape):
    enc = ENCODERS.get(name)(torch.Size(shape), EncoderConfig(name=name, hidden_sizes=[5], out_features=4), torch.nn.ReLU)
    out = enc(torch.randn(3, 2, *shape))
    assert out.shape == (3, 2, enc.out_features)


@pytest.mark.parametrize("activation", ACTIVATIONS.names())
def test_networks_are_sized_from_specs(activation):
    spec, n = obs_spec(n=13), 13
    agent = make_agent(spec, n, torch.arange(n) // 2, model({"actor.activation": activation, "critic.activation": activation}),
                       state_spec=state_spec())
    td = agent.actor(spec.rand((3,)))
    assert td[GROUP_ACTION_KEY].shape == (3, 7)
    assert td[UNIT_ACTION_KEY].shape == (3, n)
    assert td[EXCITATION_KEY].shape == (3, n)
    # critics see the privileged state, the actor does not
    assert ("state", "com") in agent.loss.qvalue_network.in_keys
    # without privileged state, the critics see exactly the observations
    plain = make_agent(spec["observation"], N, group_index(), model())
    assert set(plain.loss.qvalue_network.in_keys) == {*spec.keys(True, True), EXCITATION_KEY}
    assert ("state", "com") not in agent.probabilistic_actor.in_keys


def test_specs_with_env_batch_dims_and_sub_specs():
    spec, st = obs_spec(batch=(4,)), state_spec(batch=(4,))
    agent = make_agent(spec["observation"], N, group_index(), model(), state_spec=st["state"])
    td = agent.actor(spec.rand())
    assert td[EXCITATION_KEY].shape == (4, N)
    assert ("state", "com") in agent.loss.qvalue_network.in_keys
    # a full observation spec holding both "observation" and "state"
    full = spec.clone().update(st)
    both = make_agent(full, N, group_index(), model())
    assert set(both.loss.qvalue_network.in_keys) == set(agent.loss.qvalue_network.in_keys)


def test_actor_and_critic_keys_select_entries():
    agent = make_agent(obs_spec(), N, group_index(), model(), state_spec=state_spec(),
                       actor_keys=["joint_pos"], critic_keys=[("observation", "joint_pos"), ("state", "com")])
    assert agent.probabilistic_actor.in_keys == [("observation", "joint_pos")]
    assert set(agent.loss.qvalue_network.in_keys) == {("observation", "joint_pos"), ("state", "com"), EXCITATION_KEY}
    with pytest.raises(KeyError, match="vestibular"):
        make_agent(obs_spec(), N, group_index(), model(), actor_keys=["vestibular"])


def test_per_sense_encoder_config():
    agent = make_agent(obs_spec(), N, group_index(), model(), encoders={"touch": EncoderConfig(name="identity")})
    encoders = agent.probabilistic_actor.module[0].module.encoder.encoders
    keys = agent.probabilistic_actor.module[0].module.encoder.keys
    assert encoders[keys.index(("observation", "touch"))].out_features == 6
    assert encoders[keys.index(("observation", "joint_pos"))].out_features == 8


def test_bad_group_index_is_refused():
    with pytest.raises(ValueError, match="every group"):
        make_agent(obs_spec(), N, torch.tensor([0, 2] * (N // 2)), model())
    with pytest.raises(ValueError, match="shape"):
        make_agent(obs_spec(), N, torch.arange(N - 1), model())


def test_actions_lie_in_their_ranges():
    agent = agent_for(amplitude=0.5)
    td = agent.actor(obs_spec().rand((256,)))
    g, w, e = td[GROUP_ACTION_KEY], td[UNIT_ACTION_KEY], td[EXCITATION_KEY]
    assert g.min() >= -1 and g.max() <= 1 and g.min() < 0  # the negative half is clipped to rest
    assert w.min() >= -1 and w.max() <= 1
    assert e.min() >= 0 and e.max() <= 1
    torch.testing.assert_close(e, agent.refinement.refine(g, w))
    assert "params" not in td.keys()  # the collector stores actions, not distribution parameters


def test_deterministic_policy_is_deterministic():
    agent = agent_for(amplitude=0.5)
    obs = obs_spec().rand((5,))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a = agent.actor(obs.clone())[EXCITATION_KEY]
        b = agent.actor(obs.clone())[EXCITATION_KEY]
    torch.testing.assert_close(a, b)


# ---------------------------------------------------------------- refinement
def test_one_group_scales_all_its_units():
    g = torch.tensor([0, 1, 0, 2, 1, 0])
    ref = ActionRefinement(g, amplitude=0.5)
    group = torch.tensor([[0.2, 0.4, 0.6]])
    w = torch.tensor([[0.0, 0.5, -0.5, 1.0, 0.0, 0.2]])
    e = ref.refine(group, w)
    torch.testing.assert_close(e, (group[:, g] * (1 + 0.5 * w)))
    # changing one group's action moves exactly its units, all by the same factor on w = 0
    group2 = group.clone()
    group2[0, 0] = 0.3
    e2 = ref.refine(group2, torch.zeros_like(w))
    torch.testing.assert_close(e2[0, g == 0], torch.full((3,), 0.3))
    torch.testing.assert_close(e2[0, g != 0], group[0, g[g != 0]])


def test_refinement_clips_to_unit_interval():
    ref = ActionRefinement(torch.tensor([0, 0, 1]), amplitude=2.0)
    e = ref.refine(torch.tensor([0.9, 0.6]), torch.tensor([1.0, -1.0, 1.0]))
    torch.testing.assert_close(e, torch.tensor([1.0, 0.0, 1.0]))


def test_amplitude_schedule_effect():
    ref = ActionRefinement(group_index(), amplitude=0.0)
    group, w = torch.rand(3, K) * 0.5, torch.rand(3, N) * 2 - 1
    torch.testing.assert_close(ref.refine(group, w), group[:, group_index()])  # A = 0: group action only
    deviations = []
    for a in (0.0, 0.25, 0.5, 1.0):
        ref.set_amplitude(a)
        deviations.append((ref.refine(group, w) - group[:, group_index()]).abs().sum())
    assert deviations[0] == 0 and deviations[1] < deviations[2] < deviations[3]
    torch.testing.assert_close(deviations[3], 4 * deviations[1])  # linear in A below the clip
    with pytest.raises(ValueError):
        ref.set_amplitude(-0.1)


def test_amplitude_is_a_buffer_shared_with_the_loss_and_copies():
    agent = agent_for(amplitude=0.0, refinement_max=0.8)
    assert agent.set_refinement_amplitude(0.3) == pytest.approx(0.3)
    assert agent.loss.refinement is agent.refinement
    assert float(agent.loss.refinement.amplitude) == pytest.approx(0.3)
    assert agent.actor.state_dict()["module.1.amplitude"] == pytest.approx(0.3)
    worker = copy.deepcopy(agent.actor)
    assert float(worker.module[1].amplitude) == pytest.approx(0.3)
    agent.set_refinement_amplitude(0.7)
    worker.load_state_dict(agent.actor.state_dict())
    assert float(worker.module[1].amplitude) == pytest.approx(0.7)
    assert agent.set_refinement_amplitude(5.0) == pytest.approx(0.8)  # capped by refinement_max
    with pytest.raises(ValueError):
        agent.set_refinement_amplitude(-1.0)
    flat = agent_for(refinement_max=0.0)
    assert flat.set_refinement_amplitude(0.5) == 0.0


# ---------------------------------------------------------------- flat SAC is the special case
def test_flat_case_excitation_is_the_group_action():
    agent = agent_for(k=N, amplitude=0.0)
    td = agent.actor(obs_spec().rand((B,)))
    # flat SAC: the action is the excitation, clipped to [0, 1] as the env would clip it
    torch.testing.assert_close(td[EXCITATION_KEY], td[GROUP_ACTION_KEY].clamp(0, 1), rtol=0, atol=0)
    assert (td[EXCITATION_KEY] == 0).any()


def _grads(params):
    return [None if p.grad is None else p.grad.clone() for p in params]


def _zero(params):
    for p in params:
        p.grad = None


def test_flat_case_equals_torchrl_sac():
    agent = agent_for(k=N, amplitude=0.0, init_alpha=0.3)
    ref, _ = flat_sac_reference(agent)
    data = batch_for(obs_spec())
    shared = [p for n, p in agent.probabilistic_actor.named_parameters() if "unit_head" not in n]
    torch.manual_seed(1)
    ours = agent.loss(data.clone())
    torch.manual_seed(1)
    theirs = ref(data.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(ours[key], theirs[key])
    torch.testing.assert_close(ours["entropy_group"], theirs["entropy"])
    torch.testing.assert_close(ours["alpha_group"], theirs["alpha"])
    # gradients of the group-head actor loss, the critic loss and the temperature loss
    pairs = {
        "loss_actor": (shared, shared),  # the very same parameters
        "loss_qvalue": (list(agent.loss.qvalue_network_params.values(True, True)),
                        list(ref.qvalue_network_params.values(True, True))),
        "loss_alpha": ([agent.loss.log_alpha], [ref.log_alpha]),
    }
    for key, (mine, reference) in pairs.items():
        _zero(mine), _zero(reference)
        ours[key].backward(retain_graph=True)
        g_ours = _grads(mine)
        _zero(mine), _zero(reference)
        theirs[key].backward(retain_graph=True)
        g_theirs = _grads(reference)
        if key == "loss_alpha":
            assert g_ours[0][1] == 0  # the unit temperature is frozen while A = 0
            g_ours = [g_ours[0][0]]
        for a, b in zip(g_ours, g_theirs, strict=True):
            torch.testing.assert_close(a, b)


def test_flat_case_actor_loss_alone_equals_torchrl_sac():
    agent = agent_for(k=N, amplitude=0.0)
    ref, _ = flat_sac_reference(agent)
    data = batch_for(obs_spec())
    torch.manual_seed(3)
    ours, _ = agent.loss.actor_loss(data.clone())
    torch.manual_seed(3)
    theirs, _ = ref.actor_loss(data.clone())
    torch.testing.assert_close(ours, theirs)


# ---------------------------------------------------------------- gradient isolation
def _param_sets(agent):
    loss = agent.loss
    net = agent.probabilistic_actor.module[0].module
    return {
        "actor": list(loss.actor_network_params.values(True, True)),
        "unit_head": list(net.unit_head.parameters()),
        "critic": list(loss.qvalue_network_params.values(True, True)),
        "alpha": [loss.log_alpha],
    }


def _moved(params):
    return any(p.grad is not None and p.grad.abs().sum() > 0 for p in params)


@pytest.mark.parametrize("amplitude", [0.0, 0.5])
def test_each_loss_moves_only_its_parameters(amplitude):
    agent = agent_for(amplitude=amplitude)
    sets = _param_sets(agent)
    everything = [p for ps in sets.values() for p in ps]
    for key, own in (("loss_actor", "actor"), ("loss_qvalue", "critic"), ("loss_alpha", "alpha")):
        _zero(everything)
        agent.loss(batch_for(obs_spec()))[key].backward()
        for name, params in sets.items():
            if name == own or (own == "actor" and name == "unit_head"):
                continue
            assert not _moved(params), f"{key} moved {name}"
        assert _moved(sets[own]), f"{key} did not move {own}"
        if key == "loss_actor":
            # the unit head is inert while A = 0 and trained once A > 0
            assert _moved(sets["unit_head"]) == (amplitude > 0)
        if key == "loss_alpha":
            grad = agent.loss.log_alpha.grad
            assert grad[0] != 0 and ((grad[1] != 0) == (amplitude > 0))


@pytest.mark.parametrize("amplitude", [0.0, 0.5])
def test_critic_loss_alone_is_forwards_critic_loss_and_moves_only_the_critics(amplitude):
    """``critic_loss`` (the critic-only phase, ``optim.actor_delay_frames``) gives the same TD loss as
    ``forward`` from the same random stream (the target's draw comes first in both), the same priorities,
    and builds no actor or temperature loss: its backward reaches the critics only."""
    agent = agent_for(amplitude=amplitude)
    sets = _param_sets(agent)
    batch = batch_for(obs_spec())
    torch.manual_seed(3)
    full = agent.loss(batch.clone())
    torch.manual_seed(3)
    alone_batch = batch.clone()
    alone = agent.loss.critic_loss(alone_batch)
    torch.testing.assert_close(alone["loss_qvalue"], full["loss_qvalue"])
    assert "loss_actor" not in alone.keys() and "loss_alpha" not in alone.keys()
    torch.testing.assert_close(alone["alpha_group"], full["alpha_group"])
    assert alone_batch.get(agent.loss.tensor_keys.priority).shape == batch.batch_size
    _zero([p for ps in sets.values() for p in ps])
    alone["loss_qvalue"].backward()
    assert _moved(sets["critic"])
    for name in ("actor", "unit_head", "alpha"):
        assert not _moved(sets[name]), name


def test_shared_trunk_moves_under_the_actor_loss_only():
    agent = agent_for(amplitude=0.5)
    trunk = list(agent.probabilistic_actor.module[0].module.trunk.parameters())
    out = agent.loss(batch_for(obs_spec()))
    out["loss_qvalue"].backward(retain_graph=True)
    out["loss_alpha"].backward(retain_graph=True)
    assert not _moved(trunk)
    out["loss_actor"].backward()
    assert _moved(trunk)


# ---------------------------------------------------------------- entropy treatment and outputs
def test_outputs_and_target_entropies():
    agent = agent_for(amplitude=0.5)
    out = agent.loss(batch_for(obs_spec()))
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha_group", "alpha_unit", "entropy_group",
                "entropy_unit"):
        assert out[key].shape == () and torch.isfinite(out[key]), key
    torch.testing.assert_close(agent.loss.target_entropy, torch.tensor([-float(K), -float(N)]))
    custom = agent_for(target_entropy_group=-1.5, target_entropy_unit=-2.5)
    torch.testing.assert_close(custom.loss.target_entropy, torch.tensor([-1.5, -2.5]))
    inert = agent_for(amplitude=0.0).loss(batch_for(obs_spec()))
    assert torch.isnan(inert["entropy_unit"])  # not sampled while the unit head is inert


def test_unit_log_prob_enters_actor_and_value_when_active():
    agent = agent_for(amplitude=0.5, init_alpha=0.5)
    data = batch_for(obs_spec())
    torch.manual_seed(5)
    with_unit = agent.loss(data.clone())
    agent.loss.log_alpha.data[1] = -30.0  # unit temperature ~ 0: its terms vanish
    torch.manual_seed(5)
    without = agent.loss(data.clone())
    assert not torch.allclose(with_unit["loss_actor"], without["loss_actor"])
    assert not torch.allclose(with_unit["loss_qvalue"], without["loss_qvalue"])


def test_soft_targets_do_not_jump_when_the_amplitude_first_becomes_positive():
    """The unit head's entropy (~0.67 nat x 448 units, alpha 0.1) enters with A / A_max: crossing A = 0 ->
    the first A > 0 of walk's stage-2 ramp moves every soft Q-target by far less than the reward scale."""
    from sms.curricula import Schedule

    n, k = 448, 40
    torch.manual_seed(0)
    spec = obs_spec(n)
    agent = make_agent(spec, n, group_index(n, k), model({"actor.init_alpha": 0.1}))
    data = batch_for(spec, n=n, b=256)  # rewards ~ N(0, 1): the reward scale is 1
    reward_scale = float(data["next", "reward"].std())

    def targets(amplitude):
        agent.set_refinement_amplitude(amplitude)
        torch.manual_seed(1)  # the same group-head draws at every amplitude
        return agent.loss._compute_target_v2(data.clone())

    ramp = Schedule(start=0.0, max=0.25, ramp_frames=100_000)  # walk stage 2 (conf/curriculum/walk.yaml)
    before = targets(ramp(0))
    assert agent.loss.unit_weight() == 0.0
    first = targets(ramp(50))  # the amplitude after the first batch of the stage
    assert agent.loss.unit_weight() == pytest.approx(ramp(50) / 0.5)
    assert float((first - before).abs().max()) < 0.1 * reward_scale
    for frames in range(50, 2_000, 50):  # and no step between consecutive batches of the ramp
        assert float((targets(ramp(frames + 50)) - targets(ramp(frames))).abs().max()) < 0.1 * reward_scale
    # the step that the weight removes: the full unit term at once, ~gamma x 0.1 x 300 = 30
    agent.loss.amplitude_max = None
    stepped = targets(ramp(50))
    assert float((stepped - before).mean()) > 10 * reward_scale
    # at A = A_max the weight is 1: the full two-head objective
    agent.loss.amplitude_max = 0.5
    full = targets(0.5)
    agent.loss.amplitude_max = None
    torch.testing.assert_close(full, targets(0.5))


def test_unit_entropy_weight_scales_the_unit_terms_of_the_actor_loss():
    agent = agent_for(amplitude=0.1, init_alpha=0.5, refinement_max=0.5)
    data = batch_for(obs_spec())
    assert agent.loss.unit_weight() == pytest.approx(0.2)
    torch.manual_seed(5)
    weighted = agent.loss(data.clone())
    assert float(weighted["unit_weight"]) == pytest.approx(0.2)
    torch.manual_seed(6)
    actor_weighted, meta = agent.loss.actor_loss(data.clone())
    agent.loss.amplitude_max = None
    torch.manual_seed(5)
    full = agent.loss(data.clone())
    torch.manual_seed(6)
    actor_full, _ = agent.loss.actor_loss(data.clone())
    # the actor losses differ by exactly (1 - 0.2) alpha_U E[log pi_U] (same draws, same critics)
    torch.testing.assert_close(actor_full - actor_weighted, 0.8 * 0.5 * meta["log_prob_unit"].mean())
    # the temperature loss is not weighted
    torch.testing.assert_close(full["loss_alpha"], weighted["loss_alpha"])


def test_state_dict_round_trip_keeps_temperatures_and_amplitude():
    agent = agent_for(amplitude=0.4)
    agent.loss.log_alpha.data.copy_(torch.tensor([0.1, -0.2]))
    other = agent_for(amplitude=0.0)
    other.loss.load_state_dict(agent.loss.state_dict())
    torch.testing.assert_close(other.loss.log_alpha.data, torch.tensor([0.1, -0.2]))
    assert float(other.refinement.amplitude) == pytest.approx(0.4)


# ---------------------------------------------------------------- the update step
def test_update_moves_the_collector_policy_and_the_targets():
    agent = agent_for(amplitude=0.5)
    opts = agent.optimizers(lr=1e-2)
    assert set(opts) == {"actor", "critic", "alpha"}
    ids = [{id(p) for g in o.param_groups for p in g["params"]} for o in opts.values()]
    assert not (ids[0] & ids[1]) and not (ids[0] & ids[2]) and not (ids[1] & ids[2])
    obs = obs_spec().rand((4,))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        before = agent.actor(obs.clone())[EXCITATION_KEY]
    target_before = agent.loss.target_qvalue_network_params.clone()
    losses = agent.update(batch_for(obs_spec()), opts)
    assert torch.isfinite(losses["loss_actor"])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        after = agent.actor(obs.clone())[EXCITATION_KEY]
    assert not torch.allclose(before, after)
    assert (agent.loss.target_qvalue_network_params != target_before).any()


def test_priority_is_written():
    agent = agent_for(amplitude=0.5)
    data = batch_for(obs_spec())
    agent.loss(data)
    assert data["td_error"].shape == (B,)


def test_untrained_policy_rests_and_the_prior_sets_its_median_excitation():
    from tensordict import TensorDict
    from torchrl.data import Composite, Unbounded
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from sms.modules import make_agent

    spec = Composite(observation=Composite(joint_pos=Unbounded(shape=(12,))))
    td = TensorDict({("observation", "joint_pos"): torch.randn(512, 12)}, batch_size=[512])
    medians = {}
    for prior in (None, 0.2, -0.3):
        torch.manual_seed(0)
        agent = make_agent(spec, 20, torch.arange(20) // 2, with_overrides(ModelConfig(), {"actor.init_excitation": prior, "actor.trunk_size": 32}))
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            out = agent.actor(td.clone())
        medians[prior] = out["action", "excitation"].median().item()
        if prior is None:
            assert out["action", "group"].min() < 0  # group actions span [-1, 1]; the clip makes rest
    assert medians[None] < 0.05  # the centre of the action space is rest, not co-contraction
    assert 0.1 < medians[0.2] < 0.3
    assert medians[-0.3] == 0.0  # below rest
    with pytest.raises(ValueError, match="init_excitation"):
        make_agent(spec, 20, torch.arange(20) // 2, with_overrides(ModelConfig(), {"actor.init_excitation": 1.5}))


def test_symlog_input_transform_tames_kilonewton_forces_and_keeps_small_signals():
    from sms.modules.encoders import ENCODERS, EncoderConfig, Symlog

    x = torch.tensor([-1900.0, -0.02, 0.0, 0.02, 1900.0])
    y = Symlog()(x)
    assert y.abs().max() < 8.0  # log(1 + 1900) ~ 7.55
    torch.testing.assert_close(y[1:4], x[1:4], atol=3e-4, rtol=0)  # identity near zero
    assert torch.equal(torch.sign(y), torch.sign(x))
    enc = ENCODERS.get("mlp")(torch.Size([5]), EncoderConfig(hidden_sizes=[4], out_features=3), torch.nn.ReLU)
    raw = ENCODERS.get("mlp")(torch.Size([5]), EncoderConfig(hidden_sizes=[4], out_features=3, input_transform="none"),
                              torch.nn.ReLU)
    assert isinstance(enc[1], Symlog) and isinstance(raw[1], torch.nn.Identity)
    with pytest.raises(ValueError, match="valid choices: symlog, none"):
        ENCODERS.get("mlp")(torch.Size([5]), EncoderConfig(input_transform="zscore"), torch.nn.ReLU)


def test_sigmoid_group_activation_is_myosuites_normalisation_and_validated():
    from sms.modules import ActionRefinement

    g = torch.tensor([[-1.0, 0.0, 0.5, 1.0]])
    ref = ActionRefinement(torch.arange(4), activation="sigmoid")
    e = ref.refine(g, torch.zeros(1, 4))
    torch.testing.assert_close(e, 1.0 / (1.0 + torch.exp(-5.0 * (g - 0.5))))
    assert e[0, 0] < 0.001 and abs(e[0, 2].item() - 0.5) < 1e-6 and e[0, 3] > 0.9
    clip = ActionRefinement(torch.arange(4), activation="clip").refine(g, torch.zeros(1, 4))
    torch.testing.assert_close(clip, g.clamp(0, 1))
    with pytest.raises(ValueError, match="valid choices: clip, sigmoid"):
        ActionRefinement(torch.arange(4), activation="relu")


@pytest.mark.parametrize("activation", ["clip", "sigmoid"])
def test_loss_asks_the_critic_about_the_excitation_the_policy_applies(activation):
    """Regression: with A = 0 the loss once fed raw group actions (negative ones too) to the critic."""
    from sms.modules import ActionRefinement

    ref = ActionRefinement(torch.tensor([0, 0, 1]), activation=activation)
    g = torch.tensor([[-0.7, 0.9], [0.3, -1.0]])
    torch.testing.assert_close(ref.refine_groups(g), ref.refine(g, torch.zeros(2, 3)))
    agent = agent_for(amplitude=0.0)
    agent.refinement._level = ActionRefinement(agent.refinement.group_index, activation=activation)._level
    td = agent.actor(obs_spec().rand((64,)))
    exc, _, _ = agent.loss._draw(td, with_unit=False)
    assert exc.min() >= 0 and exc.max() <= 1
    if activation == "clip":
        assert (exc == 0).any()  # negative group actions are rest, not negative excitation


# ---------------------------------------------------------------- standardized inputs
def test_standardize_is_fitted_once_and_shared_by_actor_critics_and_targets():
    spec = obs_spec()
    torch.manual_seed(1)
    samples = spec.rand((256,))
    samples["observation", "joint_pos"] = 0.03 * torch.randn(256, 5) + 0.5  # a small, offset signal
    agent = make_agent(spec, N, group_index(), model({"encoder.input_transform": "standardize"}),
                       input_samples=samples)
    sd = agent.loss.state_dict()
    fitted = {k: v for k, v in sd.items() if k.endswith(".fitted")}
    # every encoder of the actor, both critics and both target critics is fitted
    assert fitted and all(bool(v.all()) for v in fitted.values())
    assert {k.split(".")[0] for k in fitted} == {"actor_network_params", "qvalue_network_params",
                                                 "target_qvalue_network_params"}
    # the actor's joint_pos encoder maps the samples to zero mean, unit spread
    enc = agent.probabilistic_actor.module[0].module.encoder.encoders[0]
    z = enc[1](enc[0](samples["observation", "joint_pos"]))
    assert z.mean(0).abs().max() < 1e-4 and (z.std(0) - 1).abs().max() < 1e-3
    # the critics' targets carry the critics' statistics
    means = {k: v for k, v in sd.items() if k.endswith(".mean")}
    for k, v in means.items():
        if k.startswith("target_"):
            assert torch.equal(v, means[k[len("target_"):]])
    # a state_dict round trip restores them into an unfitted agent
    fresh = make_agent(spec, N, group_index(), model({"encoder.input_transform": "standardize"}))
    assert not any(bool(v.any()) for k, v in fresh.loss.state_dict().items() if k.endswith(".fitted"))
    fresh.loss.load_state_dict(agent.loss.state_dict())
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = agent.actor(samples[:4].clone()), fresh.actor(samples[:4].clone())
    assert torch.equal(a["action", "excitation"], b["action", "excitation"])


def test_initial_scale_sets_the_untrained_group_std():
    spec = obs_spec()
    torch.manual_seed(0)
    agent = make_agent(spec, N, group_index(), model({"actor.init_scale": 0.3}))
    net = agent.probabilistic_actor.module[0].module
    td = spec.rand((64,))
    out = net(*[td.get(k) for k in agent.probabilistic_actor.module[0].in_keys])
    scale = out["group", "scale"]
    assert torch.allclose(scale, torch.full_like(scale, 0.3), atol=0.05)
    with pytest.raises(ValueError, match="init_scale"):
        make_agent(spec, N, group_index(), model({"actor.init_scale": 0.0}))


# ---------------------------------------------------------------- encoder layouts and critic layouts
LAYOUT_CASES = [(layout, critic) for layout in LAYOUTS.names() for critic in CRITICS.names()]


def layout_agent(layout, critic, k=K, amplitude=0.0, state=False, **cfg):
    torch.manual_seed(0)
    agent = make_agent(obs_spec(), N, group_index(N, k), model({"encoder.layout": layout, "critic.name": critic,
                                                                **{f"actor.{n}": v for n, v in cfg.items()}}),
                       state_spec=state_spec() if state else None)
    agent.set_refinement_amplitude(amplitude)
    return agent


def test_config_lists_every_layout_and_critic():
    from sms import config

    assert sorted(config.ENCODER_LAYOUTS) == LAYOUTS.names()
    assert sorted(config.CRITICS) == CRITICS.names()
    with pytest.raises(ValueError, match="valid choices: concat, per_sense, per_sense_fused"):
        make_agent(obs_spec(), N, group_index(), model({"encoder.layout": "flat"}))
    with pytest.raises(ValueError, match="valid choices: twin_q, twin_q_shared"):
        make_agent(obs_spec(), N, group_index(), model({"critic.name": "triple"}))
    with pytest.raises(ValueError, match="unknown key 'trunk' of ActorConfig; valid choices: activation"):
        model({"actor.trunk": 8})


@pytest.mark.parametrize("layout,critic", LAYOUT_CASES)
def test_every_layout_is_sized_from_specs_and_its_update_moves_every_network(layout, critic):
    agent = layout_agent(layout, critic, amplitude=0.5, state=True)
    td = agent.actor(obs_spec().rand((3,)))
    assert td[GROUP_ACTION_KEY].shape == (3, K) and td[EXCITATION_KEY].shape == (3, N)
    net = agent.probabilistic_actor.module[0].module
    sizes = [5, N, 6]  # joint_pos, muscle_length, touch (2 x 3)
    if layout == "concat":
        assert net.encoder.net[0].in_features == sum(sizes) and net.encoder.out_features == SMALL["encoder.out_features"]
    elif layout == "per_sense_fused":
        assert net.encoder.layers[0].shape == (3, max(sizes), SMALL["encoder.hidden_sizes"][0])
        assert net.encoder.out_features == 3 * SMALL["encoder.out_features"]
    else:
        assert [e.out_features for e in net.encoder.encoders] == [SMALL["encoder.out_features"]] * 3
    loss = agent.loss
    assert loss.shared_critic_encoder == (critic == "twin_q_shared")
    critic_keys = loss.critic_encoder.in_keys if loss.shared_critic_encoder else loss.qvalue_network.in_keys
    assert ("state", "com") in critic_keys  # the critics see the privileged state, the actor does not
    assert ("state", "com") not in agent.probabilistic_actor.in_keys
    assert ("state", "com") in loss.in_keys and ("next", "state", "com") in loss.in_keys
    assert loss.__dict__["_actor_direct"] is not None and loss.__dict__["_q_plan"] is not None
    opts = agent.optimizers(lr=1e-2)
    sets = {name: [p for g in o.param_groups for p in g["params"] if p.requires_grad] for name, o in opts.items()}
    targets = [loss.target_qvalue_network_params]
    if loss.shared_critic_encoder:
        targets.append(loss.target_critic_encoder_params)
        shared = [p for p in loss.critic_encoder_params.values(True, True) if p.requires_grad]
        assert {id(p) for p in shared} <= {id(p) for p in sets["critic"]}
    before = {k: [p.detach().clone() for p in ps] for k, ps in sets.items()}
    target_before = [t.clone() for t in targets]
    data = batch_for(obs_spec(), state=state_spec())
    losses = agent.update(data, opts)
    assert all(torch.isfinite(losses[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha"))
    for k, ps in sets.items():
        assert all(not torch.equal(a, p) for a, p in zip(before[k], ps) if p.numel() > 1), f"{k} did not all move"
    for t, t0 in zip(targets, target_before):
        assert all((a != b).any() for a, b in zip(t.values(True, True), t0.values(True, True))
                   if a.is_floating_point() and a.numel() > 1)


@pytest.mark.parametrize("layout,critic", LAYOUT_CASES)
@pytest.mark.parametrize("amplitude", [0.0, 0.3])
def test_direct_path_equals_torchrls_functional_path(layout, critic, amplitude):
    """The loss's direct path (actor net called directly, batched twin critics, their first layer's features
    part shared by the TD and actor losses) against the
    same loss through TorchRL's distribution and vmap over functional parameters."""
    fast = layout_agent(layout, critic, amplitude=amplitude, state=True, init_alpha=0.3)
    assert fast.loss.__dict__["_q_plan"].split  # (the first layer in a features and an action part)
    slow = copy.deepcopy(fast)
    slow.loss.__dict__["_actor_direct"] = None
    slow.loss.__dict__["_q_plan"] = None
    slow.loss.__dict__["_encoder_plan"] = None
    data = batch_for(obs_spec(), state=state_spec())
    torch.manual_seed(7)
    ours = fast.loss(data.clone())
    torch.manual_seed(7)
    theirs = slow.loss(data.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy_group"):
        torch.testing.assert_close(ours[key], theirs[key])
    total = ours["loss_actor"] + ours["loss_qvalue"] + ours["loss_alpha"]
    total_slow = theirs["loss_actor"] + theirs["loss_qvalue"] + theirs["loss_alpha"]
    mine = [p for o in fast.optimizers().values() for g in o.param_groups for p in g["params"] if p.requires_grad]
    ref = [p for o in slow.optimizers().values() for g in o.param_groups for p in g["params"] if p.requires_grad]
    for a, b in zip(torch.autograd.grad(total, mine, allow_unused=True),
                    torch.autograd.grad(total_slow, ref, allow_unused=True), strict=True):
        if a is None or b is None:
            assert (a is None or not a.any()) and (b is None or not b.any())
        else:
            torch.testing.assert_close(a, b)


def test_direct_path_follows_torchrls_path_over_successive_updates():
    """Three updates in a row move the parameters as TorchRL's path does (the critics' first-layer blocks are
    views of weights that each optimiser step changes in place, reused within an update)."""
    fast = layout_agent("per_sense_fused", "twin_q_shared", amplitude=0.5, state=True, init_alpha=0.3)
    slow = copy.deepcopy(fast)
    for key in ("_actor_direct", "_q_plan", "_encoder_plan"):
        slow.loss.__dict__[key] = None
    opts_fast, opts_slow = fast.optimizers(lr=1e-2), slow.optimizers(lr=1e-2)
    for step in range(3):
        data = batch_for(obs_spec(), state=state_spec())
        torch.manual_seed(step)
        fast.update(data.clone(), opts_fast)
        torch.manual_seed(step)
        slow.update(data.clone(), opts_slow)
        for (name, a), b in zip(fast.loss.named_parameters(), slow.loss.parameters(), strict=True):
            torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5, msg=f"{name} after update {step}")


def test_shared_critic_encoder_learns_from_the_critic_loss_only():
    agent = layout_agent("per_sense", "twin_q_shared", amplitude=0.5)
    loss = agent.loss
    shared = list(loss.critic_encoder_params.values(True, True))
    heads = list(loss.qvalue_network_params.values(True, True))
    actor = list(loss.actor_network_params.values(True, True))
    out = loss(batch_for(obs_spec()))
    g_actor = torch.autograd.grad(out["loss_actor"], shared + heads + actor, allow_unused=True, retain_graph=True)
    assert all(g is None or not g.any() for g in g_actor[:len(shared) + len(heads)])  # nothing of the critics
    assert any(g is not None and g.any() for g in g_actor[len(shared) + len(heads):])
    g_critic = torch.autograd.grad(out["loss_qvalue"], shared + actor, allow_unused=True)
    assert all(g is not None and g.any() for g in g_critic[:len(shared)] if g is not None)
    assert any(g is not None and g.any() for g in g_critic[:len(shared)])
    assert all(g is None or not g.any() for g in g_critic[len(shared):])
    # the critic encoder is one set of weights for both critics, the heads are one per critic
    assert all(p.shape[0] != loss.num_qvalue_nets or p.ndim == 1 for p in shared[:1])
    assert all(p.shape[0] == loss.num_qvalue_nets for p in heads)
    with pytest.raises(ValueError, match="shared"):
        flat_sac_reference(layout_agent("per_sense", "twin_q_shared", k=N))


@pytest.mark.parametrize("layout", LAYOUTS.names())
def test_flat_case_equals_torchrl_sac_in_every_layout(layout):
    agent = layout_agent(layout, "twin_q", k=N, init_alpha=0.3)
    ref, _ = flat_sac_reference(agent)
    data = batch_for(obs_spec())
    torch.manual_seed(1)
    ours = agent.loss(data.clone())
    torch.manual_seed(1)
    theirs = ref(data.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        torch.testing.assert_close(ours[key], theirs[key])
    g_ours = torch.autograd.grad(ours["loss_qvalue"], [p for p in agent.loss.qvalue_network_params.values(True, True)
                                                       if p.requires_grad])
    g_ref = torch.autograd.grad(theirs["loss_qvalue"], [p for p in ref.qvalue_network_params.values(True, True)
                                                        if p.requires_grad])
    for a, b in zip(g_ours, g_ref, strict=True):
        torch.testing.assert_close(a, b)


@pytest.mark.parametrize("transform", ["symlog", "standardize"])
def test_fused_layout_is_the_per_sense_networks_in_one_product_per_layer(transform):
    from sms.modules.encoders import FusedSenseEncoder, MultiEncoder, fit_standardizers
    from sms.modules.functional import compile_encoder

    keys = [("observation", k) for k in "abc"]
    shapes = [torch.Size([5]), torch.Size([2, 3]), torch.Size([3])]
    cfg = EncoderConfig(hidden_sizes=[8], out_features=4, input_transform=transform)
    torch.manual_seed(0)
    fused, per_sense = (cls(keys, shapes, {}, cfg, torch.nn.ReLU) for cls in (FusedSenseEncoder, MultiEncoder))
    xs = [torch.randn(7, 5), torch.randn(7, 2, 3), torch.randn(7, 3)]
    samples = [3 * torch.randn(50, 5) + 1, torch.randn(50, 2, 3) - 2, 0.1 * torch.randn(50, 3)]
    # (the fused statistics, fitted on the padded layout, are each sense's own where it has features)
    fitted = transform == "standardize"
    assert (fit_standardizers(fused, samples), fit_standardizers(per_sense, samples)) == (
        (1, 3) if fitted else (0, 0))
    # the batched plan over two stacked copies (the twin critics) gives each copy the module's output
    plan, _ = compile_encoder(fused)
    params = {tuple(k.split(".")): torch.stack([v, v]) for k, v in
              list(fused.named_parameters()) + list(fused.named_buffers())}
    stacked, is_stacked = plan(params, 2, xs)
    assert is_stacked
    torch.testing.assert_close(stacked, torch.stack([fused(*xs)] * 2))
    with torch.no_grad():  # the per-sense weights, each sense's block of the fused ones
        for i, enc in enumerate(per_sense.encoders):
            for j, lin in enumerate(m for m in enc.modules() if isinstance(m, torch.nn.Linear)):
                fused.layers[2 * j][i] = 0.0
                fused.layers[2 * j][i, :lin.in_features] = lin.weight.t()
                fused.layers[2 * j + 1][i] = lin.bias
    torch.testing.assert_close(fused(*xs), per_sense(*xs))
    # the padding rows of the first layer start at zero and get no gradient
    fresh = FusedSenseEncoder(keys, shapes, {}, cfg, torch.nn.ReLU)
    assert not fresh.layers[0][0, 5:].any() and not fresh.layers[0][2, 3:].any()
    fresh(*xs).sum().backward()
    assert not fresh.layers[0].grad[0, 5:].any() and not fresh.layers[0].grad[2, 3:].any()
    # each sense's block is initialised with that sense's fan-in, as its own nn.Linear
    assert fresh.layers[1][2].abs().max() <= 3 ** -0.5 and fresh.layers[1][1].abs().max() <= 6 ** -0.5


def test_every_layout_reports_its_entry_widths():
    from sms.modules.encoders import LAYOUTS

    keys = [("observation", k) for k in "abc"]
    shapes = [torch.Size([5]), torch.Size([2, 3]), torch.Size([3])]
    cfg = EncoderConfig(hidden_sizes=[8], out_features=4)
    widths = {name: LAYOUTS.get(name)(keys, shapes, {}, cfg, torch.nn.ReLU).entry_widths() for name in LAYOUTS.names()}
    assert widths["per_sense"] == widths["per_sense_fused"] == [(5, 4), (6, 4), (3, 4)]
    assert widths["concat"] == [(5, None), (6, None), (3, None)]


def test_concat_layout_refuses_per_sense_overrides_and_images():
    from sms.modules.encoders import ConcatEncoder

    cfg = EncoderConfig(hidden_sizes=[], out_features=4)
    enc = ConcatEncoder([("observation", "a"), ("observation", "b")], [torch.Size([3]), torch.Size([2, 2])], {}, cfg,
                        torch.nn.ReLU)
    assert enc(torch.randn(5, 3), torch.randn(5, 2, 2)).shape == (5, 4) and enc.net[0].in_features == 7
    with pytest.raises(ValueError, match="per_sense layout"):
        ConcatEncoder([("observation", "a")], [torch.Size([3])], {"a": EncoderConfig(name="identity")}, cfg,
                      torch.nn.ReLU)
    with pytest.raises(ValueError, match="not images"):
        ConcatEncoder([("observation", "vision_left")], [torch.Size([8, 8, 3])], {}, cfg, torch.nn.ReLU)


def test_concat_layout_standardizes_the_concatenation_once():
    spec = obs_spec()
    torch.manual_seed(1)
    samples = spec.rand((256,))
    samples["observation", "joint_pos"] = 0.03 * torch.randn(256, 5) + 0.5
    agent = make_agent(spec, N, group_index(), model({"encoder.layout": "concat",
                                                        "encoder.input_transform": "standardize"}),
                       input_samples=samples)
    fitted = {k: v for k, v in agent.loss.state_dict().items() if k.endswith(".fitted")}
    assert len(fitted) == 3 and all(bool(v.all()) for v in fitted.values())  # actor, critics (stacked), targets
    enc = agent.probabilistic_actor.module[0].module.encoder
    z = enc.transform(enc.concatenated(*[samples.get(k) for k in enc.keys]))
    assert z[:, :5].mean(0).abs().max() < 1e-4 and (z[:, :5].std(0) - 1).abs().max() < 1e-3


def test_tanh_normal_rsample_is_torchrls_draw():
    from torchrl.modules import TanhNormal

    from sms.modules.actor import tanh_normal_rsample

    loc = torch.randn(64, 7, requires_grad=True)
    scale = torch.rand(64, 7) + 0.1
    torch.manual_seed(3)
    a, lp = tanh_normal_rsample(loc, scale)
    torch.manual_seed(3)
    b, lp_ref = TanhNormal(loc, scale, low=-1.0, high=1.0).rsample_and_log_prob()
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(lp, lp_ref)
    torch.testing.assert_close(torch.autograd.grad(lp.sum() + a.sum(), loc)[0],
                               torch.autograd.grad(lp_ref.sum() + b.sum(), loc)[0])


def test_polyak_update_is_torchrls_soft_update():
    from torchrl.objectives import SoftUpdate

    ours, theirs = layout_agent("concat", "twin_q_shared"), layout_agent("concat", "twin_q_shared")
    reference = SoftUpdate(theirs.loss, tau=ours.tau)
    for agent in (ours, theirs):
        with torch.no_grad():
            for p in agent.loss.parameters():
                p.add_(0.5)
    ours.target_updater.step()
    reference.step()
    for name in ("target_qvalue_network_params", "target_critic_encoder_params"):
        for a, b in zip(getattr(ours.loss, name).values(True, True), getattr(theirs.loss, name).values(True, True)):
            torch.testing.assert_close(a, b)
