//! (being written: dynamics/task helper)
