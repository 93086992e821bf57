//! The AVX2 pair loops of the default (Wendland) solver give the scalar loops' bits, and the
//! solver gives the checksums it gave before they existed.
//!
//! The expected checksums were taken on commit 2673d77 (the parent of the AVX2 loops, which
//! had only the scalar loops; `git worktree add /tmp/old 2673d77` and this file's `checksum`
//! in a throwaway test there), in release, on 1 and 2 threads. FNV-1a as in `muller_bits.rs`.

use isotrack_core::{Scene, Simulation};

mod common;
use common::{obstacles, state_hash, stepped, DAM_BREAK};

/// The obstacle scene of `muller_bits.rs` at a spacing whose particle count is not a multiple
/// of the AVX group of eight.
const SPACING: f64 = 0.021;

/// The particle count and the FNV-1a of positions, velocities, densities and neighbor counts
/// (id order) and the time after `steps` steps on `threads` threads, AVX2 loops on or off.
fn checksum(text: &str, steps: u64, threads: usize, simd: bool) -> (usize, u64) {
    let sim = stepped(text, steps, threads, simd);
    (sim.len(), state_hash(&sim, true))
}

/// (scene, steps, expected particle count, checksum at 2673d77). PBF is not here: since its
/// substeps skip the WCSPH densities pass (session 15) no AVX2 loop of this file runs under
/// it, and its own loops changed (the Chebyshev iterations); `tests/pbf.rs` checks that it
/// gives the same bits on 1 and 2 threads.
fn cases() -> Vec<(&'static str, String, u64, usize, u64)> {
    vec![
        ("dam_break", DAM_BREAK.to_string(), 300, 1440, 8658976431740396889),
        ("dam_break", DAM_BREAK.to_string(), 2000, 1440, 7519209500601861475),
        ("obstacles", obstacles(SPACING), 300, 1170, 17070308565664678599),
        ("obstacles", obstacles(SPACING), 2000, 1170, 8607507209929539628),
    ]
}

#[test]
fn the_solver_gives_the_bits_it_gave_before_the_avx2_loops() {
    #[cfg(target_arch = "x86_64")]
    if !std::arch::is_x86_feature_detected!("avx2") {
        eprintln!("this CPU has no AVX2: only the scalar loops are checked");
    }
    for (name, text, steps, n, want) in cases() {
        for threads in [1, 2] {
            for simd in [true, false] {
                let got = checksum(&text, steps, threads, simd);
                assert_eq!(
                    got,
                    (n, want),
                    "{name}, {steps} steps, {threads} threads, simd {simd}: {got:?}, 2673d77 gave {want}"
                );
            }
        }
    }
}

#[test]
fn the_obstacle_scene_leaves_a_partial_group_of_eight() {
    // So the scalar tail of each chunk runs beside the AVX2 groups in the checksums above.
    let scene = Scene::parse(&obstacles(SPACING), None).unwrap();
    assert_ne!(Simulation::new(&scene, 0).unwrap().len() % 8, 0);
}
