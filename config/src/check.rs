//! Range checks that serde cannot express, each naming the key it refuses.
//!
//! Non-finite numbers never reach these: [`RunFile`](crate::RunFile) refuses them in any
//! section. The checks still test finiteness, because configs are also built in code.

use std::net::IpAddr;

use crate::error::ConfigError;

type R = Result<(), ConfigError>;

/// `v` > 0 and finite.
pub fn positive(key: &str, v: f64) -> R {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(key, v, "must be a finite number > 0"))
    }
}

/// `v` >= 0 and finite.
pub fn non_negative(key: &str, v: f64) -> R {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(key, v, "must be a finite number >= 0"))
    }
}

/// `v` finite (any sign).
pub fn finite(key: &str, v: f64) -> R {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::invalid(key, v, "must be a finite number"))
    }
}

/// `lo` <= `v` <= `hi`.
pub fn within(key: &str, v: f64, lo: f64, hi: f64) -> R {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            v,
            format!("must be in [{lo}, {hi}]"),
        ))
    }
}

/// `lo` < `v` < `hi`.
pub fn between(key: &str, v: f64, lo: f64, hi: f64) -> R {
    if v.is_finite() && v > lo && v < hi {
        Ok(())
    } else {
        Err(ConfigError::invalid(
            key,
            v,
            format!("must be in ({lo}, {hi})"),
        ))
    }
}

/// An integer count of at least `min`.
pub fn at_least(key: &str, v: u64, min: u64) -> R {
    if v >= min {
        Ok(())
    } else {
        Err(ConfigError::invalid(key, v, format!("must be >= {min}")))
    }
}

/// An address a server binds to and its clients connect to: an IP literal, and not an
/// unspecified one (0.0.0.0 or ::), which no client can dial and which would publish the
/// endpoint on every interface.
pub fn connectable_ip(key: &str, v: &str) -> R {
    match v.parse::<IpAddr>() {
        Ok(ip) if !ip.is_unspecified() => Ok(()),
        Ok(_) => Err(ConfigError::invalid(
            key,
            v,
            "an unspecified address binds every interface and cannot be connected to; name one \
             (127.0.0.1 for this machine)",
        )),
        Err(_) => Err(ConfigError::invalid(
            key,
            v,
            "must be an IP address such as 127.0.0.1",
        )),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_check_refuses_what_it_names() {
        assert!(positive("k", 1e-9).is_ok());
        for v in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(positive("k", v).is_err(), "{v}");
        }
        assert!(non_negative("k", 0.0).is_ok() && non_negative("k", -0.1).is_err());
        assert!(finite("k", -3.0).is_ok() && finite("k", f64::NEG_INFINITY).is_err());
        assert!(within("k", 1.0, 0.0, 1.0).is_ok() && within("k", 1.01, 0.0, 1.0).is_err());
        assert!(between("k", 0.5, 0.0, 1.0).is_ok() && between("k", 0.0, 0.0, 1.0).is_err());
        assert!(at_least("k", 1, 1).is_ok() && at_least("k", 0, 1).is_err());
        assert!(connectable_ip("run.metrics_host", "127.0.0.1").is_ok());
        assert!(connectable_ip("run.metrics_host", "::1").is_ok());
        for bad in ["0.0.0.0", "::", "localhost", ""] {
            let e = connectable_ip("run.metrics_host", bad).unwrap_err();
            assert!(e.to_string().contains("run.metrics_host"), "{e}");
        }
        let e = positive("sim.camera.fov_rad", 0.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "config value sim.camera.fov_rad = 0: must be a finite number > 0"
        );
    }
}
