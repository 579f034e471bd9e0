//! Fuzz entry point of `--set` parsing (ARCHITECTURE.md, "Fuzzing"), shared by the property
//! tests (`config/tests/fuzz_set.rs`) and the cargo-fuzz target `set` (`fuzz/`).

use crate::file::RunFile;

/// `data` as `--set` flags, one per line, applied to an empty run file, checked and written back
/// as text; true when every override was taken and the result passed the check. Must never
/// panic.
pub fn set_spec(data: &[u8]) -> bool {
    let Ok(text) = std::str::from_utf8(data) else {
        return false;
    };
    let mut file = RunFile::new();
    let mut ok = true;
    for spec in text.lines() {
        ok &= file.set_spec(spec).is_ok();
    }
    let _ = file.to_text();
    ok && file.check().is_ok()
}
