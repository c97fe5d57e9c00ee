"""DDPGConfig.precision: the update's network passes in bf16 where asked (or where 'auto' finds native bf16),
with the weights, losses and optimiser in fp32; fp32 changes nothing."""

import numpy as np
import pytest
import torch

from control.agents import AgentConfig, AgentConfigError, DDPGAgent, DDPGConfig, ObservationLayout
from perception import devices
from tests.control.agents.image_batch import image_batch


def _batch(n=32, seed=0):
    return image_batch(n, seed)


def _agent(precision):
    return DDPGAgent(AgentConfig(architecture="cam-active-abstr"), DDPGConfig(precision=precision), 7, 2, 4,
                     ObservationLayout(), (64, 64, 3), seed=0)


def _conv_output_dtypes(agent, batch):
    seen = set()
    hooks = [m.register_forward_hook(lambda m, i, o: seen.add(o.dtype))
             for net in (agent.actor, agent.critic) for m in net.modules() if isinstance(m, torch.nn.Conv2d)]
    try:
        values = agent.update(batch)
    finally:
        for h in hooks:
            h.remove()
    return seen, values


@pytest.mark.parametrize("precision, dtype", [("fp32", torch.float32), ("bf16", torch.bfloat16)])
def test_the_updates_convolutions_compute_in_the_chosen_precision_and_the_weights_stay_fp32(precision, dtype):
    agent = _agent(precision)
    seen, values = _conv_output_dtypes(agent, _batch())
    assert seen == {dtype}
    assert all(np.isfinite(v) for v in values.values())
    for net in (agent.actor, agent.critic, agent.actor_target, agent.critic_target):
        assert {p.dtype for p in net.parameters()} == {torch.float32}
    assert all(s["exp_avg"].dtype == torch.float32 for s in agent.critic_opt.state.values())


def test_bf16_updates_learn_the_same_direction_as_fp32():
    """Ten updates on one batch from the same weights: the critic's loss falls in both precisions, and the
    bf16 critic ends near the fp32 one (bf16 keeps 8 bits of mantissa, so close, not equal)."""
    batch = _batch()
    losses = {}
    for precision in ("fp32", "bf16"):
        agent = _agent(precision)
        losses[precision] = [agent.update(batch)["critic_loss"] for _ in range(10)]
    for p, ls in losses.items():
        assert ls[-1] < ls[0], (p, ls)
    np.testing.assert_allclose(losses["bf16"], losses["fp32"], rtol=0.1, atol=1e-3)


def test_acting_stays_fp32_whatever_the_updates_precision():
    agent = _agent("bf16")
    b = _batch(4)
    a = agent.act(b.obs, b.goal, b.image, explore=False)
    assert a.dtype == np.float64 and a.shape == (4, 4)
    np.testing.assert_allclose(a, _agent("fp32").act(b.obs, b.goal, b.image, explore=False))


def test_auto_takes_bf16_only_where_the_device_computes_it_natively(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.setattr(devices, "native_bf16", lambda device: False)
    assert devices.resolve_precision("auto", cpu) == "fp32"
    assert devices.resolve_precision("bf16", cpu) == "bf16"  # asked for: emulated, but what the user asked
    monkeypatch.setattr(devices, "native_bf16", lambda device: True)
    assert devices.resolve_precision("auto", cpu) == "bf16"
    assert devices.resolve_precision("fp32", cpu) == "fp32"


def test_native_bf16_reads_the_cpus_flags(monkeypatch, tmp_path):
    import builtins

    real_open = builtins.open
    for flags, expected in (("fpu avx2 avx512f", False), ("fpu avx512f avx512_bf16", True), ("fpu amx_bf16 amx_tile", True)):
        info = tmp_path / "cpuinfo"
        info.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
        monkeypatch.setattr(builtins, "open", lambda p, *a, **k: real_open(info if p == "/proc/cpuinfo" else p, *a, **k))
        assert devices.native_bf16(torch.device("cpu")) is expected, flags


def test_an_unknown_precision_is_refused_with_the_choices():
    with pytest.raises(AgentConfigError, match="'auto', 'fp32' or 'bf16'"):
        DDPGConfig(precision="fp16")
    with pytest.raises(devices.DeviceError, match="auto, fp32, bf16"):
        devices.resolve_precision("half", torch.device("cpu"))
