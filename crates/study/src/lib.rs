//! `study`: the experiment configuration and presets, and (later) the study itself.
