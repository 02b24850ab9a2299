"""Training-step layouts give the same numbers: length-sorted chunks equal one padded forward per column, a
batch trained as shards on threads has the whole batch's gradient, and the same seed repeats a run."""

from __future__ import annotations

import pytest

from vlmgloc.config import EncoderConfig, FinetuneConfig
from vlmgloc.semantic.triplets import Triplet

TEXTS = [
    "chair; desk; monitor",
    "a [Quasi-Static] backpack; bookshelf; door; whiteboard with diagrams; two office chairs; a printer",
    "door",
    "window; radiator; plant in a pot; filing cabinet; coat rack; fire extinguisher; trash bin; sofa",
    "monitor; keyboard",
    "poster; clock; table; lamp; shelf with binders; sink",
]


def _triplets(n: int) -> list[Triplet]:
    return [
        Triplet(
            anchor=TEXTS[i % 6],
            positive=TEXTS[(i + 1) % 6],
            negative=TEXTS[(i + 3) % 6],
            kind="query_map",
            augmentation="",
            hard=False,
        )
        for i in range(n)
    ]


@pytest.fixture(scope="module")
def lora_model():
    pytest.importorskip("peft")
    import torch
    from peft import LoraConfig

    from vlmgloc.semantic.finetune.training import _load_base

    model = _load_base(EncoderConfig())
    for module in model.modules():
        if isinstance(module, torch.nn.Dropout):
            module.p = 0.0
    model.add_adapter(LoraConfig(r=4, lora_alpha=8, lora_dropout=0.0, target_modules=["query", "value"], bias="none"))
    model.max_seq_length = 64
    return model


def _columns(model, triplets):
    return [model.tokenize([getattr(t, c) for t in triplets]) for c in ("anchor", "positive", "negative")]


def _gradient(model):
    import torch

    grads = [p.grad.flatten().clone() for p in model.parameters() if p.requires_grad]
    for p in model.parameters():
        p.grad = None
    return torch.cat(grads)


def test_length_sorted_chunks_embed_like_one_padded_forward_per_column(lora_model):
    import torch

    from vlmgloc.semantic.finetune.training import length_sorted_embeddings

    lora_model.eval()
    columns = _columns(lora_model, _triplets(6))
    with torch.no_grad():
        padded = [lora_model(c)["sentence_embedding"] for c in columns]
        for chunk in (1, 4, 18):
            sorted_ = length_sorted_embeddings(lora_model, columns, chunk)
            assert [tuple(s.shape) for s in sorted_] == [tuple(p.shape) for p in padded]
            for a, b in zip(padded, sorted_):
                assert float((a - b).abs().max()) < 1e-5


def test_shards_on_threads_give_the_whole_batch_loss_and_gradient(lora_model):
    import torch

    from vlmgloc.semantic.finetune.training import _DropoutStreams, _triplet_loss

    lora_model.train()
    columns = _columns(lora_model, _triplets(5))
    whole_loss = _triplet_loss(lora_model, FinetuneConfig(length_chunk=None))
    value = whole_loss(columns, None)
    value.backward()
    whole = _gradient(lora_model)
    assert float(whole.abs().max()) > 0
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        sharded = _triplet_loss(lora_model, FinetuneConfig(length_chunk=4))
        columns = _columns(lora_model, _triplets(5))
        shard_value = sharded.backward_in_shards(columns, step=0, shards=2, streams=_DropoutStreams())
    finally:
        torch.set_num_threads(threads)
    assert abs(float(shard_value) - float(value.detach())) < 1e-5
    assert float((_gradient(lora_model) - whole).abs().max()) < 1e-5 * float(whole.abs().max())


def test_shard_dropout_streams_repeat_for_a_seed_and_differ_between_shards():
    import torch

    from vlmgloc.semantic.finetune.training import _DropoutStreams, _seeded_dropout

    streams = _DropoutStreams()
    dropout = _seeded_dropout(0.5, streams)
    dropout.train()
    x = torch.ones(4, 64)
    streams.use(0, 3, 0)
    first = dropout(x)
    streams.use(0, 3, 0)
    assert torch.equal(dropout(x), first)
    streams.use(0, 3, 1)
    assert not torch.equal(dropout(x), first)
    assert set(torch.unique(first).tolist()) <= {0.0, 2.0}
    dropout.eval()
    assert torch.equal(dropout(x), x)


@pytest.mark.parametrize("workers", [1, 2])
def test_same_seed_repeats_the_loss_curve(workers):
    pytest.importorskip("peft")
    pytest.importorskip("datasets")
    from vlmgloc.semantic.finetune.training import train_lora

    cfg = FinetuneConfig(
        batch_size=4, max_steps=2, epochs=1, learning_rate=1e-3, train_workers=workers, torch_threads=1, rank=4
    )
    runs = [train_lora(_triplets(8), cfg, progress=False, loss_triplets=_triplets(2)) for _ in range(2)]
    assert len(runs[0].loss_history) == 2
    assert runs[0].loss_history == runs[1].loss_history
    assert len(runs[0].step_seconds) == 2
    assert 0.0 <= runs[0].padding_share < 1.0
