//! Ctrl-C and SIGTERM as a flag the supervision loop polls: proto's process-wide stop flag
//! (sticky; the first stop signal's number is kept).

/// Installs the handler for SIGINT and SIGTERM.
pub fn install() -> std::io::Result<()> {
    hippo_proto::stop::install()
}

/// True once Ctrl-C or SIGTERM arrived.
pub fn stop_requested() -> bool {
    hippo_proto::stop::requested()
}

/// The signal that asked for the stop, if any.
pub fn stop_signal() -> Option<i32> {
    hippo_proto::stop::signal()
}

#[cfg(test)]
mod tests {
    use super::*;
    use signal_hook::consts::SIGTERM;

    #[test]
    fn a_sigterm_is_seen_as_a_stop_with_its_number() {
        install().unwrap();
        assert_eq!(stop_signal(), None);
        signal_hook::low_level::raise(SIGTERM).unwrap();
        assert!(stop_requested());
        assert_eq!(stop_signal(), Some(SIGTERM));
    }
}
