//! `physics.kernel = "muller"` is the solver the paper study (`isotrack reproduce`) ran with,
//! bit for bit: the state after N steps hashes to the value the pre-fix solver gave.
//!
//! The expected checksums were obtained by running this file's `checksum` on the parent of
//! the Wendland fix, commit 11e6ea9 (`git worktree add /tmp/old 11e6ea9`, this file's
//! `checksum` and scenes in a throwaway test there, the scenes without the `kernel` key,
//! which that solver did not know), in release, on 1 and 2 threads (identical, as every
//! pass is deterministic). They are FNV-1a over the f32 bit patterns of all positions and
//! velocities in id order, then the f64 bits of the simulated time.

use isotrack_core::{Kernel, Scene};

mod common;
use common::{obstacles, state_hash, stepped, DAM_BREAK};

/// FNV-1a of the state after `steps` single steps on a pool of `threads` threads.
fn checksum(text: &str, steps: u64, threads: usize) -> u64 {
    state_hash(&stepped(text, steps, threads, true), false)
}

/// The scene with `kernel = name` in a `[physics]` table appended (neither scene has one).
fn with_kernel(text: &str, name: &str) -> String {
    assert!(!text.contains("[physics]"));
    format!("{text}\n[physics]\nkernel = \"{name}\"\n")
}

fn check(text: &str, name: &str, expected: &[(u64, u64)]) {
    let text = with_kernel(text, "muller");
    assert_eq!(Scene::parse(&text, None).unwrap().params.kernel, Kernel::Muller);
    for &(steps, want) in expected {
        for threads in [1, 2] {
            let got = checksum(&text, steps, threads);
            assert_eq!(
                got, want,
                "{name}, {steps} steps, {threads} threads: {got:#018x}, the pre-fix solver gave {want:#018x}"
            );
        }
    }
}

#[test]
fn muller_kernel_reproduces_the_pre_fix_solver_on_dam_break() {
    // 11e6ea9, dam_break.toml (1440 particles): t = 0.037248 s after 200 steps, 0.355891 s
    // after 2000.
    check(
        DAM_BREAK,
        "dam_break",
        &[(200, 0x981497471dad7ba4), (2000, 0xb494920ecb7ef3dc)],
    );
}

#[test]
fn muller_kernel_reproduces_the_pre_fix_solver_with_obstacles_and_a_drag() {
    // 11e6ea9, `obstacles(0.02)` (1305 particles): t = 0.037472 s after 200 steps, 0.352380 s after
    // 2000.
    check(
        &obstacles(0.02),
        "obstacles",
        &[(200, 0x4143d586bbcdb5ec), (2000, 0xceda5038bf43b3b2)],
    );
}

#[test]
fn wendland_is_the_default_and_differs_from_muller() {
    let default = checksum(DAM_BREAK, 200, 1);
    assert_eq!(checksum(&with_kernel(DAM_BREAK, "wendland"), 200, 1), default);
    assert_eq!(checksum(&with_kernel(DAM_BREAK, "wendland"), 200, 2), default);
    assert_ne!(checksum(&with_kernel(DAM_BREAK, "muller"), 200, 1), default);
}
