//! (being written: geometry/vision helper)
