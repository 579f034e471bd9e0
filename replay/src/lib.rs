//! hippo-replay (placeholder until its issue lands).
