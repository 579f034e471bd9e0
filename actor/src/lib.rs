//! hippo-actor (placeholder until its issue lands).
