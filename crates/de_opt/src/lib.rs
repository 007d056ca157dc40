//! de_opt (placeholder until filled by the core work).
