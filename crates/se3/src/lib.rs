//! se3 (placeholder until filled by the core work).
