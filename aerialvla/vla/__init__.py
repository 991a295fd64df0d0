"""The vision-language-action model trained on the curated shards, and the policy it flies.

- `tokenizer`: the compact model's offline tokenizer (digits one token each) and how an example
  (prompt + action text) becomes token ids and a loss mask, for any tokenizer.
- `tower`: the EfficientNet-Lite0 vision tower with ImageNet weights from its wheel, as a
  transformers model a Llava config can name.
- `model`: the compact Llava model built from a config, and a local Llava checkpoint with LoRA.
- `data`: the shard index, the trajectory split, the seeded epoch plan (shuffle buffer,
  oversampling), the worker-process loader, the image preprocessing and the collator.
- `features`: the frozen tower's features, computed once per dataset and cached.
- `decoding`: constrained decoding (every output parses) with a KV cache: greedy digits, or the mode or median of each axis's exact distribution over its 99 bins.
- `validation`: held-out figures (per-axis accuracy against the majority class, LAND, hint use).
- `training`: the training loop with exact resume.
- `checkpoint`: the checkpoint folder and the policy behind `aerialvla.eval.registry.load_policy(DIR)`.
- `card`: the training card.
"""
