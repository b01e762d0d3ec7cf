"""Speaker policies: per-step, on-device decisions of when the agent captions its view.

    from jaxplore import speaker
    sp = speaker.parse_speaker("depth:1.5", family="small")
    state = sp.init()
    spoke, state = sp.speak(state, speaker.speaker_input(env_state), key)   # one robot

base.py holds the input/state pytrees and reductions, policies.py the speakers (the paper's
always / depth / objects / activation, and novelty), verified.py the verified-novelty speaker
(proposes views on device, speaks the drafted captions that are grounded in the view, name a
landmark not yet said and fit the view by CLIP-S), activation.py the CLIP activation scalar
and its calibration, registry.py the spec strings and the paper's thresholds per family.
"""
from jaxplore.speaker.activation import (PAPER_A, PAPER_ACTIVATION_LOQ, activation_value,
                                         calibrate_activation)
from jaxplore.speaker.base import (RELEVANT_FRACTION, SpeakerInput, SpeakerState,
                                   category_area, init_state, mean_depth, nameable_categories,
                                   relevant_categories, relevant_instances, speaker_input)
from jaxplore.speaker.policies import (Activation, Always, Depth, Novelty, Objects, Speaker,
                                       speak_over)
from jaxplore.speaker.registry import (PAPER_THRESHOLDS, SPEAKERS, paper_specs, parse_speaker,
                                       register)
from jaxplore.speaker.verified import (PRESETS, SWEEP_GRID, Draft, Verified, category_fraction,
                                       drafts_from, mentions, verify_over)

__all__ = [
    "PAPER_A", "PAPER_ACTIVATION_LOQ", "PAPER_THRESHOLDS", "PRESETS", "RELEVANT_FRACTION",
    "SPEAKERS", "SWEEP_GRID", "Activation", "Always", "Depth", "Draft", "Novelty", "Objects",
    "Speaker", "SpeakerInput", "SpeakerState", "Verified", "activation_value",
    "calibrate_activation", "category_area", "category_fraction", "drafts_from", "init_state",
    "mean_depth", "mentions", "nameable_categories", "paper_specs", "parse_speaker", "register",
    "relevant_categories", "relevant_instances", "speak_over", "speaker_input", "verify_over",
]
