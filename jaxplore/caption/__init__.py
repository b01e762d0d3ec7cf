"""Captioning: tokenizer, CLIP (ViT and modified-ResNet), the encoder-decoder captioner,
jitted decoding (greedy / beam search with a KV cache), XE and SCST training steps.

The data flow is data → tokenizer → clip (grid features) → captioner → decode, with
train.py holding the optimisation steps and cider.py the host-side SCST reward. Trained
models come back with load.py (`load_clip`, `load_captioner`: checkpoint + sidecar, no
training code) and run with infer.py (encoders, dataset features, batched captions);
views.py renders the described-views datasets.
"""
