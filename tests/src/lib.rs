//! Cross-process tests live in `dds/`; this crate has no library code.
