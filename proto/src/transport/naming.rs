//! Resource names: the run-id prefix and the versioned service names.
//!
//! Every file iceoryx2 creates for a run starts with [`prefix`] (`config.global.prefix`), so two
//! runs never open each other's services, and a run's leftovers are found by name. A run id may
//! not contain '.', so `hippo.<run_id>.` can never be a prefix of another run's prefix.

use iceoryx2::config::Config;
use iceoryx2::prelude::{FileName, Path, SemanticString};

use super::TransportError;
use crate::config::RunConfig;

/// Namespace of all service names.
pub const SERVICE_ROOT: &str = "hippo";

/// The file-name prefix of every resource of run `run_id`.
pub fn prefix(run_id: &str) -> String {
    format!("{SERVICE_ROOT}.{run_id}.")
}

/// `hippo/v<version>/<base>`: the pub-sub service.
pub fn service_name(base: &str, version: u32) -> String {
    format!("{SERVICE_ROOT}/v{version}/{base}")
}

/// `hippo/v<version>/<base>/ready`: its companion event service (publishers notify, the
/// subscriber's listener wakes up).
pub fn event_name(base: &str, version: u32) -> String {
    format!("{}/ready", service_name(base, version))
}

/// The protocol version and base of a name made by [`service_name`] or [`event_name`]; the
/// event suffix is stripped, so both map to the same base.
pub fn parse_service_name(name: &str) -> Option<(u32, &str)> {
    let rest = name.strip_prefix(SERVICE_ROOT)?.strip_prefix("/v")?;
    let slash = rest.find('/')?;
    let version: u32 = rest[..slash].parse().ok()?;
    let base = &rest[slash + 1..];
    let base = base.strip_suffix("/ready").unwrap_or(base);
    Some((version, base))
}

/// The iceoryx2 config of a run: default limits, our prefix, this user's private root folder.
pub fn iceoryx_config(run: &RunConfig) -> Result<Config, TransportError> {
    run.validate().map_err(|_| TransportError::BadRunId {
        run_id: run.run_id.clone(),
        why: "use 1-32 of [A-Za-z0-9_-]",
    })?;
    let root = super::root::root_dir()?;
    let mut config = config_at(&root)?;
    let p = prefix(&run.run_id);
    config.global.prefix = FileName::new(p.as_bytes()).map_err(|_| TransportError::BadRunId {
        run_id: run.run_id.clone(),
        why: "not usable in a file name",
    })?;
    Ok(config)
}

/// iceoryx2's default config with its root folder at `root`.
pub(crate) fn config_at(root: &std::path::Path) -> Result<Config, TransportError> {
    let mut config = Config::default();
    let text = root.to_string_lossy();
    let path = Path::new(text.as_bytes()).map_err(|e| TransportError::UnsafeRoot {
        path: text.to_string(),
        why: format!("not usable as iceoryx2's root: {e:?}"),
    })?;
    config.global.set_root_path(&path);
    Ok(config)
}

/// The protocol versions other than `ours` under which a service of kind `base` exists in this
/// run (found by listing the run's services).
pub fn foreign_versions(
    config: &Config,
    base: &str,
    ours: u32,
) -> Result<Vec<u32>, TransportError> {
    use iceoryx2::service::Service as _;
    let mut found = Vec::new();
    super::Ipc::list(config, |details| {
        if let Some((version, b)) = parse_service_name(details.static_details.name().as_str())
            && b == base
            && version != ours
            && !found.contains(&version)
        {
            found.push(version);
        }
        iceoryx2::prelude::CallbackProgression::Continue
    })
    .map_err(|e| TransportError::ice("service list", base, e))?;
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        assert_eq!(service_name("transitions", 1), "hippo/v1/transitions");
        assert_eq!(event_name("transitions", 7), "hippo/v7/transitions/ready");
        assert_eq!(
            parse_service_name("hippo/v1/transitions"),
            Some((1, "transitions"))
        );
        assert_eq!(
            parse_service_name("hippo/v999/transitions/ready"),
            Some((999, "transitions"))
        );
        assert_eq!(parse_service_name("hippo/vx/transitions"), None);
        assert_eq!(parse_service_name("other/v1/transitions"), None);
    }

    #[test]
    fn prefixes_of_different_runs_never_nest() {
        // "a" vs "a_b": without the '.' terminator one prefix would start the other.
        assert!(!prefix("a_b").starts_with(&prefix("a")));
        assert!(!prefix("a").starts_with(&prefix("a_b")));
    }

    #[test]
    fn bad_run_ids_are_refused() {
        for id in ["", "has.dot", "has/slash", "x".repeat(33).as_str()] {
            let run = RunConfig::for_run(id);
            assert!(
                matches!(iceoryx_config(&run), Err(TransportError::BadRunId { .. })),
                "{id:?}"
            );
        }
        let ok = RunConfig::for_run("test-1_a");
        assert!(iceoryx_config(&ok).is_ok());
    }
}
