//! kde (placeholder until filled by the core work).
