"""bfloat16 ANN products (dock.train.mixed_precision): exact maths of the cast, the cache's life, the fallback, a run."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
import yaml

from dock.train import mixed_precision
from dock.train.config import Algo, load_train_config
from dock.train.mixed_precision import Bf16Weights, recast_after_step
from dock.train.networks import TwinQ
from dock.train.sac import Trainer


def test_product_is_the_bf16_rounded_product_widened_and_grads_flow_to_the_float32_weight():
    torch.manual_seed(0)
    x = torch.randn(3, 4, 8, requires_grad=True)
    w = torch.randn(3, 8, 5, requires_grad=True)
    cache = Bf16Weights()
    y = cache.matmul(x, w)
    assert y.dtype == torch.float32
    expected = torch.matmul(x.detach().bfloat16(), w.detach().bfloat16()).float()
    assert torch.equal(y.detach(), expected)
    g = torch.randn_like(y)
    y.backward(g)
    gb = g.bfloat16()
    assert torch.equal(x.grad, torch.matmul(gb, w.detach().bfloat16().transpose(1, 2)).float())
    assert torch.equal(w.grad, torch.matmul(x.detach().bfloat16().transpose(1, 2), gb).float())
    assert w.grad.dtype == torch.float32


def test_linear_matches_nn_linear_to_bf16_rounding_and_sums_the_weight_grad_over_the_batch():
    torch.manual_seed(1)
    lin = torch.nn.Linear(16, 8)
    x = torch.randn(32, 16)
    cache = Bf16Weights()
    y = cache.linear(x, lin.weight, lin.bias)
    ref = lin(x)
    assert torch.allclose(y, ref, rtol=2e-2, atol=2e-2)
    y.sum().backward()
    assert lin.weight.grad.shape == lin.weight.shape
    assert torch.allclose(lin.weight.grad, torch.ones(8, 32) @ x, rtol=2e-2, atol=5e-2)


def test_weights_are_cast_once_per_optimiser_step_not_once_per_call():
    torch.manual_seed(0)
    q = TwinQ(6, 1, (32, 32, 16))
    q.use_bf16_matmul(True)
    opt = torch.optim.Adam(q.parameters(), lr=1e-3, fused=True)
    recast_after_step(opt, q.bf16)
    x, a = torch.randn(8, 6), torch.randn(8, 1)
    q(x, a)
    first = q.bf16.casts
    assert first == 2  # the two hidden-to-hidden layers; first and last layers stay float32
    for _ in range(3):
        q(x, a)
    assert q.bf16.casts == first
    before = q(x, a).detach()
    q(x, a).pow(2).mean().backward()
    opt.step()  # fused Adam changes the weights without bumping their version: the hook recasts
    after = q(x, a).detach()
    assert q.bf16.casts == first + 2
    assert not torch.equal(before, after)
    with torch.no_grad():  # an in-place change outside an optimiser (Polyak, load_state_dict) bumps the version
        q.weights[1].mul_(0.5)
    q(x, a)
    assert q.bf16.casts == first + 3


def test_cpu_flags_are_read_from_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu sse avx512f avx512_bf16 amx_tile amx_bf16\n")
    mixed_precision.cpu_bf16_flags.cache_clear()
    try:
        assert set(mixed_precision.cpu_bf16_flags(str(info))) == {"amx_bf16", "avx512_bf16"}
        info.write_text("flags\t\t: fpu sse avx2\n")
        mixed_precision.cpu_bf16_flags.cache_clear()
        assert mixed_precision.cpu_bf16_flags(str(info)) == ()
    finally:
        mixed_precision.cpu_bf16_flags.cache_clear()


def _smoke_trainer(tmp_path: Path, algo: Algo) -> Trainer:
    cfg = load_train_config("smoke", ann_matmul_bf16=True, total_steps=150, learning_starts=50)
    return Trainer.create(tmp_path / algo.value, "kenv", algo, cfg, 0, "cpu")


@pytest.mark.parametrize("algo", [Algo.ASAC, Algo.HSAC])
def test_smoke_run_with_the_switch_records_the_precision_it_used(tmp_path, monkeypatch, algo):
    monkeypatch.setattr(mixed_precision, "cpu_bf16_flags", lambda *a: ("amx_bf16",))
    trainer = _smoke_trainer(tmp_path, algo)
    assert trainer.ann_bf16 and trainer.qf.bf16 is not None
    summary = trainer.train(progress=False)
    assert summary["global_step"] == 150
    doc = yaml.safe_load((trainer.run_dir / "config.yaml").read_text())
    assert doc["ann_matmul"] == "bfloat16" and doc["train"]["ann_matmul_bf16"] is True
    for p in trainer.qf.parameters():
        assert p.dtype == torch.float32 and torch.isfinite(p).all()


def test_switch_falls_back_to_float32_with_one_line_where_the_cpu_lacks_bf16(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(mixed_precision, "cpu_bf16_flags", lambda *a: ())
    trainer = _smoke_trainer(tmp_path, Algo.ASAC)
    assert not trainer.ann_bf16 and trainer.qf.bf16 is None and trainer.actor.bf16 is None
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "float32" in err[0] and "ann_matmul_bf16" in err[0]
    trainer.train(progress=False)
    assert yaml.safe_load((trainer.run_dir / "config.yaml").read_text())["ann_matmul"] == "float32"


def test_paper_cpu_config_is_the_papers_network_and_trains(tmp_path):
    cfg = load_train_config("paper-cpu")
    assert cfg.hidden == (512, 512, 384) and cfg.time_steps == 16 and cfg.ann_matmul_bf16 and cfg.spike_matmul_bf16
    assert cfg.total_steps <= 20_000  # a budget a 2-core machine trains in about an hour
    tiny = load_train_config("paper-cpu", total_steps=60, learning_starts=50, batch_size=8, buffer_size=100)
    trainer = Trainer.create(tmp_path / "paper-cpu", "kenv", Algo.HSAC, tiny, 0, "cpu")
    assert trainer.train(progress=False)["global_step"] == 60
    assert [w.shape[2] for w in trainer.qf.weights][:3] == [512, 512, 384]
