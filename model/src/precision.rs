//! The arithmetic of the network's heavy layers: f32, or bf16 on matrix units.
//!
//! Mixed precision, by hand rather than through libtorch's autocast (which tch exposes for CUDA
//! only): the parameters stay f32 (the "master weights" the optimiser updates); in bf16 mode the
//! forward pass casts the image and the weights of the three convolutions and of the feature layer
//! to bf16, runs those layers there, and casts the 128 features back to f32. The shared layer,
//! the heads, the distributions and every loss reduction stay f32. The casts are differentiable,
//! so the gradients reach the f32 parameters in f32. On CPUs with AMX or AVX-512 BF16, oneDNN
//! runs those convolutions and matrix products on the matrix units (`brg_conv_fwd:..._amx`).
//!
//! bf16 keeps f32's exponent range with an 8-bit mantissa (relative rounding ~0.4 %), so it
//! needs no loss scaling; the price is noise in the features, measured by `learner-bench`'s
//! `bf16_loss_rel_diff` and bounded by the test `bf16_loss_terms_agree_with_f32`.

use serde::{Deserialize, Serialize};
use tch::{Device, Kind};

/// `learner.precision` / `actor.precision`: what the config asks for.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum PrecisionPref {
    /// bf16 where the hardware computes it natively (a CPU with AMX-BF16 or AVX-512 BF16, or a
    /// CUDA device), else f32.
    #[default]
    Auto,
    F32,
    Bf16,
}

/// The arithmetic a network computes its heavy layers in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Precision {
    #[default]
    F32,
    Bf16,
}

impl Precision {
    /// The tensor kind of the heavy layers.
    pub fn kind(self) -> Kind {
        match self {
            Precision::F32 => Kind::Float,
            Precision::Bf16 => Kind::BFloat16,
        }
    }

    /// Name as in the config.
    pub fn name(self) -> &'static str {
        match self {
            Precision::F32 => "f32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl PrecisionPref {
    /// The precision to run with on `device`. `Auto` on a CPU reads the CPU's flags
    /// ([`cpu_has_native_bf16`]); on CUDA it picks bf16 (native since Ampere; set "f32" on older
    /// GPUs, where bf16 is emulated and slow).
    pub fn resolve(self, device: Device) -> Precision {
        match self {
            PrecisionPref::F32 => Precision::F32,
            PrecisionPref::Bf16 => Precision::Bf16,
            PrecisionPref::Auto => match device {
                Device::Cpu if cpu_has_native_bf16() => Precision::Bf16,
                Device::Cpu => Precision::F32,
                _ => Precision::Bf16,
            },
        }
    }
}

/// Whether this CPU computes bf16 products natively: the `amx_bf16` or `avx512_bf16` flag in
/// `/proc/cpuinfo` (Linux). Anything else, including an unreadable file, answers false: f32 is
/// always correct, bf16 without hardware support is only slower.
pub fn cpu_has_native_bf16() -> bool {
    std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|s| cpuinfo_has_native_bf16(&s))
}

/// [`cpu_has_native_bf16`] on the text of `/proc/cpuinfo`.
pub fn cpuinfo_has_native_bf16(cpuinfo: &str) -> bool {
    cpuinfo.lines().filter(|l| l.starts_with("flags")).any(|l| {
        l.split_whitespace()
            .any(|f| f == "amx_bf16" || f == "avx512_bf16")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_flags_decide_auto() {
        let amx = "processor\t: 0\nflags\t\t: fpu sse2 avx512f amx_bf16 amx_tile\n";
        let avx = "flags\t\t: fpu avx512f avx512_bf16\n";
        let none = "flags\t\t: fpu sse2 avx2 avx512f\nmodel name\t: amx_bf16 in a name\n";
        assert!(cpuinfo_has_native_bf16(amx));
        assert!(cpuinfo_has_native_bf16(avx));
        assert!(!cpuinfo_has_native_bf16(none));
        assert!(!cpuinfo_has_native_bf16(""));
    }

    #[test]
    fn explicit_choices_win_over_the_hardware() {
        assert_eq!(PrecisionPref::F32.resolve(Device::Cpu), Precision::F32);
        assert_eq!(PrecisionPref::Bf16.resolve(Device::Cpu), Precision::Bf16);
        assert_eq!(
            PrecisionPref::Auto.resolve(Device::Cpu),
            if cpu_has_native_bf16() {
                Precision::Bf16
            } else {
                Precision::F32
            }
        );
    }
}
