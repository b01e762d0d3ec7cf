"""Captioning: tokenizer, CLIP (ViT and modified-ResNet), the encoder-decoder captioner,
jitted decoding (greedy / beam search with a KV cache), XE and SCST training steps.

The data flow is data → tokenizer → clip (grid features) → captioner → decode, with
train.py holding the optimisation steps and cider.py the host-side SCST reward.
"""
