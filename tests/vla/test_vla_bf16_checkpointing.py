"""The path a GPU run takes, run on the CPU (torch has both there): bf16 autocast with the frozen base
weights in bf16, and gradient checkpointing, each training the tiny Llava with LoRA."""

import numpy as np
import pytest
import torch
from vla_factory import tiny_base_config

from aerialvla.vla.data import open_runs
from aerialvla.vla.model import torch_threads, weighted_loss
from aerialvla.vla.training import Trainer, _optimizer

STEPS = 8
FALL = 0.1  # nats of mean label-token loss over the STEPS steps on one batch (observed: 0.25)


@pytest.fixture(autouse=True)
def one_thread():
    with torch_threads(1):  # as `train` runs (cfg.threads): two threads on a busy 2-core machine crawl
        yield


def _trainer(tiny_base, tiny_run, tmp_path, **flags):
    cfg = tiny_base_config(tiny_base, lr=1e-2)  # the preset's 2e-4 moves a random tiny model too slowly for 8 steps
    torch.manual_seed(cfg.seed)
    trainer = Trainer(cfg, open_runs([tiny_run]), tmp_path, progress=False, **flags)
    trainer.model.train()
    return trainer


def _micro(trainer):
    it = trainer.micro_batches(0, 0)
    return [next(it) for _ in range(trainer.accumulation)]


def _losses(trainer, steps=STEPS):
    """Mean label-token loss of each of `steps` optimizer steps on one fixed batch."""
    opt = _optimizer(trainer.model, trainer.cfg)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1.0)
    micro = _micro(trainer)
    out = []
    for _ in range(steps):
        ce, tokens = trainer.step(opt, sched, micro)
        out.append(ce / tokens)
    return out


def _trained(trainer):
    return {n: p for n, p in trainer.model.named_parameters() if p.requires_grad}


def test_bf16_autocast_trains_lora_with_the_base_in_bf16(tiny_base, tiny_run, tmp_path):
    trainer = _trainer(tiny_base, tiny_run, tmp_path, bf16=True)
    frozen = {p.dtype for p in trainer.model.parameters() if not p.requires_grad}
    assert frozen == {torch.bfloat16} and {p.dtype for p in _trained(trainer).values()} == {torch.float32}
    q = next(m for n, m in trainer.model.named_modules() if n.endswith("language_model.layers.0.self_attn.q_proj"))
    seen = []
    q.register_forward_hook(lambda m, i, o: seen.append(o.dtype))
    losses = _losses(trainer)
    assert seen and set(seen) == {torch.bfloat16}  # the projection ran under autocast
    assert all(np.isfinite(losses)) and losses[-1] < losses[0] - FALL, losses
    assert {p.dtype for p in _trained(trainer).values()} == {torch.float32}  # the optimizer updates float32 weights


def test_gradient_checkpointing_recomputes_each_layer_and_gives_the_same_gradients(tiny_base, tiny_run, tmp_path):
    plain = _trainer(tiny_base, tiny_run, tmp_path)
    checked = _trainer(tiny_base, tiny_run, tmp_path, checkpointing=True)
    layers = [t.model.get_base_model().model.language_model.layers[0] for t in (plain, checked)]
    assert [layer.gradient_checkpointing for layer in layers] == [False, True]
    calls = [0, 0]
    for i, layer in enumerate(layers):  # on entering a module inside the layer's forward, which a checkpoint
        # replays (an exit hook would not see the replay: it stops once the saved tensors are back)
        layer.self_attn.register_forward_pre_hook(lambda *a, i=i: calls.__setitem__(i, calls[i] + 1))
    grads = []
    for t in (plain, checked):  # one forward and backward over the same micro-batches, the same dropout draws
        torch.manual_seed(1)
        total = float(sum(t.batch(rows)["weights"][:, 1:].sum() for rows, _ in _micro(t)))
        for rows, pixels in _micro(t):
            loss, _ = weighted_loss(t.model, t.batch(rows), t.images(rows, pixels), total)
            loss.backward()
        grads.append({n: p.grad.clone() for n, p in _trained(t).items()})
    n_micro = len(_micro(plain))
    assert calls == [n_micro, 2 * n_micro]  # checkpointed: each layer runs again in the backward pass
    assert grads[0].keys() == grads[1].keys()
    assert all(torch.allclose(grads[0][k], grads[1][k], rtol=1e-5, atol=1e-7) for k in grads[0])
    for p in _trained(checked).values():
        p.grad = None
    losses = _losses(checked)
    assert losses[-1] < losses[0] - FALL, losses


def test_both_at_once_as_on_a_gpu_trains(tiny_base, tiny_run, tmp_path):
    losses = _losses(_trainer(tiny_base, tiny_run, tmp_path, bf16=True, checkpointing=True))
    assert all(np.isfinite(losses)) and losses[-1] < losses[0] - FALL, losses
