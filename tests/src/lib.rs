//! Helpers for the multi-process tests of the pipeline.
