"""``optim.precision``: bfloat16 matrix products in the update, float32 where rounding would bias it."""
import pytest
import torch

from sms.modules import make_agent
from sms.modules.precision import PRECISIONS, full_precision, update_autocast
from tests.test_modules import N, batch_for, group_index, model, obs_spec

#: the default layout (fused sense encoders, one critic encoder shared by the twins: the direct plans)
DEFAULT_LAYOUT = {"encoder.layout": "per_sense_fused", "critic.name": "twin_q_shared", "encoder.hidden_sizes": []}
LOSSES = ("loss_qvalue", "loss_actor", "loss_alpha")


def _agent(layout):
    torch.manual_seed(0)
    agent = make_agent(obs_spec(), N, group_index(N, 4), model(layout))
    agent.set_refinement_amplitude(0.5)
    return agent


@pytest.mark.parametrize("layout", [DEFAULT_LAYOUT, {}], ids=["fused_shared", "per_sense_twin"])
def test_bfloat16_changes_the_products_not_the_float32_losses(layout):
    agent = _agent(layout)
    batch = batch_for(obs_spec())
    out = {}
    for precision in PRECISIONS:
        torch.manual_seed(3)
        with update_autocast("cpu", precision):
            out[precision] = agent.loss(batch.clone())
    for key in LOSSES:
        a, b = out["float32"][key], out["bfloat16"][key]
        assert b.dtype == torch.float32, key
        torch.testing.assert_close(b, a, rtol=0.05, atol=0.05)
    # the option does something: bfloat16 products round differently
    assert any(not torch.equal(out["float32"][k], out["bfloat16"][k]) for k in LOSSES)


def test_under_bfloat16_the_encoders_round_and_the_heads_and_q_do_not():
    agent = _agent(DEFAULT_LAYOUT)
    loss = agent.loss
    batch = batch_for(obs_spec())
    net = agent.probabilistic_actor.module[0].module
    entries = [batch.get(k) for k in agent.probabilistic_actor.module[0].in_keys]
    with update_autocast("cpu", "bfloat16"):
        assert net.features(*entries).dtype == torch.bfloat16  # the trunk's products ran in bfloat16
        assert all(t.dtype == torch.float32 for t in net.distribution_params(*entries))  # the heads did not
        features = loss._critic_features(batch, "online")
        assert features[0].dtype == torch.bfloat16
        q = loss._q(batch, features, batch.get(("action", "excitation")), "online")
        assert q.dtype == torch.float32 and q.shape == (2, batch.shape[0])
    # outside the update (the acting policy) nothing changes
    assert net.features(*entries).dtype == torch.float32
    with full_precision(torch.ones(2)) as x:
        assert x.dtype == torch.float32 and not torch.is_autocast_enabled("cpu")


def test_a_bfloat16_update_keeps_parameters_gradients_and_optimiser_state_float32():
    agent = _agent(DEFAULT_LAYOUT)
    opts = agent.optimizers(lr=1e-3)
    params = [p for p in agent.loss.parameters() if p.requires_grad]
    before = [p.detach().clone() for p in params]
    losses = agent.update(batch_for(obs_spec()), opts, precision="bfloat16")
    assert all(v.dtype == torch.float32 for v in losses.values() if v.is_floating_point())
    assert all(p.dtype == torch.float32 for p in params)
    assert all(p.grad is None or p.grad.dtype == torch.float32 for p in params)
    assert any(not torch.equal(a, p) for a, p in zip(before, params))
    for opt in opts.values():
        for state in opt.state.values():
            assert all(v.dtype == torch.float32 for k, v in state.items() if k != "step")


def test_an_unknown_precision_is_refused_with_the_choices():
    with pytest.raises(ValueError, match="float32, bfloat16"):
        update_autocast("cpu", "float16")
    from tests.test_config_keys import TINY, _typed
    from sms.config import validate

    with pytest.raises(ValueError, match=r"optim.precision must be one of float32, bfloat16, got 'half'"):
        validate(_typed(*TINY, "optim.precision=half"))
    validate(_typed(*TINY, "optim.precision=bfloat16"))
