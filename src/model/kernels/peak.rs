//! One core's FMA peak for a kernel, derived as FMA units x lanes x 2 FLOP x clock, with the clock
//! measured here: a chain of dependent integer additions runs at one addition per cycle on every
//! x86_64 and aarch64 core, so its rate is the clock the core runs at now (boost included, which
//! the nominal frequency in /proc/cpuinfo is not). The addend is a register, not an immediate:
//! Intel cores from Golden Cove on (Sapphire and Emerald Rapids Xeons) fold additions of
//! immediates at register renaming, several a cycle, and such a chain reads four times the clock.

use std::time::Instant;

use super::Isa;

/// FMA pipes per core assumed: two on Zen 2 to 5 and on Intel's server cores from Skylake-SP Gold
/// (one on some smaller cores, where the peak below is twice the truth).
pub const FMA_UNITS: usize = 2;

/// The peak and how it was derived.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FmaPeak {
    pub fma_units: usize,
    pub lanes: usize,
    pub clock_ghz: f64,
    pub gflops: f64,
}

impl FmaPeak {
    /// The peak of one core running `isa`; None for a kernel without FMA or where the clock cannot
    /// be measured (an architecture other than x86_64 and aarch64).
    pub fn measure(isa: Isa) -> Option<FmaPeak> {
        let (lanes, fused) = isa.lanes_and_fma();
        let clock_ghz = measured_clock_ghz()?;
        fused.then(|| FmaPeak {
            fma_units: FMA_UNITS,
            lanes,
            clock_ghz,
            gflops: (FMA_UNITS * lanes * 2) as f64 * clock_ghz,
        })
    }

    /// `2 FMA units x 8 lanes x 2 FLOP x 3.20 GHz = 102.4 GFLOP/s`.
    pub fn derivation(&self) -> String {
        format!(
            "{} FMA units x {} lanes x 2 FLOP x {:.2} GHz = {:.1} GFLOP/s",
            self.fma_units, self.lanes, self.clock_ghz, self.gflops
        )
    }
}

/// Additions per timed run: about a millisecond, short enough that some run of [`RUNS`] goes
/// without being preempted on a busy machine.
const ADDITIONS: u64 = 8 * 400_000;
const RUNS: usize = 200;

/// The clock in GHz: the fastest of [`RUNS`] timed chains of dependent additions.
pub fn measured_clock_ghz() -> Option<f64> {
    let fastest =
        (0..RUNS).filter_map(|_| time_dependent_additions()).fold(f64::INFINITY, f64::min);
    fastest.is_finite().then(|| ADDITIONS as f64 / fastest / 1e9)
}

/// Seconds for [`ADDITIONS`] additions of a register, each waiting for the one before (8 per loop
/// turn; the loop counter is an independent chain).
fn time_dependent_additions() -> Option<f64> {
    let mut turns = ADDITIONS / 8;
    let mut x = 0u64;
    let start = Instant::now();
    #[cfg(target_arch = "x86_64")]
    // SAFETY: register arithmetic only.
    unsafe {
        std::arch::asm!(
            "2:",
            "add {x}, {one}", "add {x}, {one}", "add {x}, {one}", "add {x}, {one}",
            "add {x}, {one}", "add {x}, {one}", "add {x}, {one}", "add {x}, {one}",
            "sub {n}, 1",
            "jnz 2b",
            x = inout(reg) x, n = inout(reg) turns, one = in(reg) 1u64,
            options(nomem, nostack),
        );
    }
    #[cfg(target_arch = "aarch64")]
    // SAFETY: register arithmetic only.
    unsafe {
        std::arch::asm!(
            "2:",
            "add {x}, {x}, {one}", "add {x}, {x}, {one}", "add {x}, {x}, {one}", "add {x}, {x}, {one}",
            "add {x}, {x}, {one}", "add {x}, {x}, {one}", "add {x}, {x}, {one}", "add {x}, {x}, {one}",
            "subs {n}, {n}, 1",
            "b.ne 2b",
            x = inout(reg) x, n = inout(reg) turns, one = in(reg) 1u64,
            options(nomem, nostack),
        );
    }
    let seconds = start.elapsed().as_secs_f64();
    std::hint::black_box((x, turns));
    (cfg!(any(target_arch = "x86_64", target_arch = "aarch64")) && x == ADDITIONS)
        .then_some(seconds)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_measured_clock_is_a_plausible_cpu_clock() {
        if let Some(ghz) = measured_clock_ghz() {
            assert!((0.3..8.0).contains(&ghz), "{ghz} GHz");
        }
    }

    #[test]
    fn the_peak_multiplies_units_lanes_two_and_the_clock() {
        let peak = FmaPeak { fma_units: 2, lanes: 8, clock_ghz: 3.2, gflops: 102.4 };
        assert_eq!(peak.derivation(), "2 FMA units x 8 lanes x 2 FLOP x 3.20 GHz = 102.4 GFLOP/s");
        assert_eq!(
            FmaPeak::measure(Isa::Portable).is_some(),
            Isa::Portable.lanes_and_fma().1 && measured_clock_ghz().is_some()
        );
    }
}
