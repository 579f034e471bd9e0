//! hippo-learner (placeholder until its issue lands).
