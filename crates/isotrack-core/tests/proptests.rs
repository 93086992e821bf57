//! Fuzzing with proptest (issue 8): the scene parser and the model loader must never panic,
//! never hang and never allocate what a hostile input claims, on arbitrary input and on
//! mutated valid files. Every `Err` must carry a non-empty one-line-able message.
//!
//! `cargo test --release --test proptests` runs the default case count (part of `make
//! test`); `PROPTEST_CASES=100000 cargo test --release --test proptests -- --nocapture` is
//! the long run (`make fuzz`). Each target prints its executions and time.

use isotrack_core::{Model, Scene};
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use std::time::{Duration, Instant};

const SCENES: [&str; 6] = [
    include_str!("../../../python/isotrack/scenes/dam_break.toml"),
    include_str!("../../../python/isotrack/scenes/bunny.toml"),
    include_str!("../../../python/isotrack/scenes/double_dam_break.toml"),
    include_str!("../../../python/isotrack/scenes/falling_water.toml"),
    include_str!("../../../python/isotrack/scenes/pool_mouse.toml"),
    include_str!("../../../python/isotrack/scenes/train.toml"),
];

/// Any single input slower than this counts as a hang (generous: shared CI machines).
const SLOW: Duration = Duration::from_secs(2);

/// Cases per target: `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// Run `strategy` through `check` for the configured number of cases and report the rate.
fn fuzz<S: Strategy>(name: &str, default_cases: u32, strategy: S, check: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: std::fmt::Debug,
{
    let n = cases(default_cases);
    let mut runner = TestRunner::new(Config {
        cases: n,
        failure_persistence: None,
        ..Config::default()
    });
    let t0 = Instant::now();
    let result = runner.run(&strategy, |v| {
        let t = Instant::now();
        let r = check(v);
        prop_assert!(t.elapsed() < SLOW, "one input took {:?}", t.elapsed());
        r
    });
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "fuzz {name}: {n} cases in {secs:.2} s ({:.0} exec/s)",
        n as f64 / secs.max(1e-9)
    );
    if let Err(e) = result {
        panic!("{name}: {e}");
    }
}

fn err_message_ok(e: &isotrack_core::Error) -> Result<(), TestCaseError> {
    let m = e.to_string();
    prop_assert!(!m.trim().is_empty(), "empty error message");
    Ok(())
}

// --- mutations ---------------------------------------------------------------------------

#[derive(Debug, Clone)]
enum Mutation {
    Flip(usize, u8),
    Set(usize, u8),
    Insert(usize, Vec<u8>),
    Delete(usize, usize),
    Truncate(usize),
    /// Copy a slice of the input elsewhere (duplicates keys, tables, numbers).
    Splice(usize, usize, usize),
}

fn mutation() -> impl Strategy<Value = Mutation> {
    let tokens: Vec<&'static [u8]> = vec![
        b"=",
        b"[",
        b"]",
        b"[[",
        b"]]",
        b"{",
        b"}",
        b",",
        b"\n",
        b"\"",
        b"'",
        b"#",
        b".",
        b"-",
        b"0",
        b"1e308",
        b"-1e308",
        b"nan",
        b"inf",
        b"-inf",
        b"0.0",
        b"-0.0",
        b"1e-300",
        b"1e30",
        b"18446744073709551615",
        b"9223372036854775807",
        b"-1",
        b"true",
        b"\xff",
        b"\xc3",
        b"\xe2\x82",
        b"[[fluid]]\n",
        b"[[obstacle]]\n",
        b"[[drag]]\n",
        b"[physics]\n",
        b"[domain]\n",
        b"circle = { center = [0.5, 0.5], radius = 1e300 }\n",
        b"polygon = [[0.0, 0.0], [1.0, 0.0]]\n",
        b"spacing = 1e-9\n",
        b"frames = 0\n",
    ];
    prop_oneof![
        (any::<usize>(), 1u8..=255).prop_map(|(i, b)| Mutation::Flip(i, b)),
        (any::<usize>(), any::<u8>()).prop_map(|(i, b)| Mutation::Set(i, b)),
        (any::<usize>(), prop::sample::select(tokens)).prop_map(|(i, t)| Mutation::Insert(i, t.to_vec())),
        (any::<usize>(), prop::collection::vec(any::<u8>(), 1..8)).prop_map(|(i, b)| Mutation::Insert(i, b)),
        (any::<usize>(), 1usize..40).prop_map(|(i, n)| Mutation::Delete(i, n)),
        any::<usize>().prop_map(Mutation::Truncate),
        (any::<usize>(), 1usize..60, any::<usize>()).prop_map(|(a, n, b)| Mutation::Splice(a, n, b)),
    ]
}

fn apply(data: &mut Vec<u8>, m: &Mutation) {
    let len = data.len();
    match m {
        Mutation::Flip(i, b) if len > 0 => data[i % len] ^= b,
        Mutation::Set(i, b) if len > 0 => data[i % len] = *b,
        Mutation::Insert(i, t) => {
            let at = i % (len + 1);
            data.splice(at..at, t.iter().copied());
        }
        Mutation::Delete(i, n) if len > 0 => {
            let a = i % len;
            data.drain(a..(a + n).min(len));
        }
        Mutation::Truncate(i) => data.truncate(i % (len + 1)),
        Mutation::Splice(a, n, b) if len > 0 => {
            let a = a % len;
            let piece: Vec<u8> = data[a..(a + n).min(len)].to_vec();
            let at = b % (len + 1);
            data.splice(at..at, piece);
        }
        _ => {}
    }
}

// --- scene parser ------------------------------------------------------------------------

fn check_scene(text: &str, spacing: Option<f64>) -> Result<(), TestCaseError> {
    match Scene::parse(text, spacing) {
        Ok(s) => {
            let p = &s.params;
            for (name, v) in [
                ("d", p.d),
                ("h", p.h),
                ("k", p.k),
                ("rho0", p.rho0),
                ("frame_dt", p.frame_dt),
            ] {
                prop_assert!(v.is_finite() && v > 0.0, "accepted scene has {name} = {v}");
            }
            prop_assert!(p.mu.is_finite() && p.mu >= 0.0);
            prop_assert!(!s.fluids.is_empty());
        }
        Err(e) => err_message_ok(&e)?,
    }
    Ok(())
}

#[test]
fn fuzz_scene_parser_arbitrary_strings() {
    fuzz("scene/arbitrary-string", 2000, any::<String>(), |s| {
        check_scene(&s, None)
    });
}

#[test]
fn fuzz_scene_parser_toml_like_strings() {
    // Strings made of TOML tokens reach much deeper into the parser than random text.
    let tok = prop::sample::select(vec![
        "name",
        "spacing",
        "frames",
        "frame_dt",
        "domain",
        "min",
        "max",
        "open",
        "physics",
        "fluid",
        "obstacle",
        "drag",
        "rect",
        "polygon",
        "circle",
        "center",
        "radius",
        "velocity",
        "path",
        "start",
        "end",
        "rho0",
        "gravity",
        "sound_speed",
        "viscosity",
        "h_factor",
        "jitter",
        "drag_speed_cap",
        " = ",
        "[",
        "]",
        "[[",
        "]]",
        "{",
        "}",
        ", ",
        "\n",
        "\"x\"",
        "0.0",
        "1.0",
        "0.02",
        "-1",
        "1e300",
        "nan",
        "inf",
        "true",
        "600",
        "0",
        ".",
        "#",
        "'",
    ]);
    fuzz("scene/toml-tokens", 2000, prop::collection::vec(tok, 0..80), |v| {
        check_scene(&v.concat(), None)
    });
}

#[test]
fn fuzz_scene_parser_mutated_builtins() {
    let strat = (
        0usize..SCENES.len(),
        prop::collection::vec(mutation(), 1..6),
        prop::option::of(-1.0f64..0.2),
    );
    fuzz("scene/mutated-builtin", 3000, strat, |(k, muts, spacing)| {
        let mut data = SCENES[k].as_bytes().to_vec();
        for m in &muts {
            apply(&mut data, m);
        }
        check_scene(&String::from_utf8_lossy(&data), spacing)
    });
}

#[test]
fn scene_parser_accepts_every_builtin() {
    for s in SCENES {
        Scene::parse(s, None).unwrap();
    }
}

// --- model loader ------------------------------------------------------------------------

/// A valid isotrack model file built by hand (no safetensors writer): 8-byte LE header
/// length, JSON header (`__metadata__` + tensor entries), then the raw f32 data.
fn model_file(layers: &[usize], seed: u32) -> Vec<u8> {
    model_file_with(layers, seed, None)
}

/// As [`model_file`], with the `layers` metadata entry replaced by `meta_layers` if given.
fn model_file_with(layers: &[usize], seed: u32, meta_layers: Option<&str>) -> Vec<u8> {
    let mut entries = Vec::new();
    let mut data: Vec<u8> = Vec::new();
    let mut x = seed.wrapping_mul(2654435761).wrapping_add(1);
    let mut push = |name: String, shape: Vec<usize>, data: &mut Vec<u8>| {
        let start = data.len();
        for _ in 0..shape.iter().product::<usize>() {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            data.extend_from_slice(&((x as f32 / u32::MAX as f32) - 0.5).to_le_bytes());
        }
        entries.push(format!(
            "\"{name}\":{{\"dtype\":\"F32\",\"shape\":{shape:?},\"data_offsets\":[{start},{}]}}",
            data.len()
        ));
    };
    for k in 0..layers.len() - 1 {
        push(format!("layers.{k}.weight"), vec![layers[k + 1], layers[k]], &mut data);
        push(format!("layers.{k}.bias"), vec![layers[k + 1]], &mut data);
    }
    let nf = layers[0];
    let feats: Vec<String> = ["x", "y", "p", "rho", "N"][..nf]
        .iter()
        .map(|s| format!("\\\"{s}\\\""))
        .collect();
    let ones = vec!["1.0"; nf].join(",");
    let zeros = vec!["0.0"; nf].join(",");
    let layers_s = meta_layers
        .map(str::to_string)
        .unwrap_or_else(|| layers.iter().map(|v| v.to_string()).collect::<Vec<_>>().join(","));
    let meta = format!(
        "\"__metadata__\":{{\"format\":\"isotrack-model\",\"version\":\"1\",\"arch\":\"proposed\",\
         \"layers\":\"[{layers_s}]\",\"activation\":\"leaky_relu\",\"negative_slope\":\"0.01\",\
         \"features\":\"[{}]\",\"feature_mean\":\"[{zeros}]\",\"feature_std\":\"[{ones}]\",\
         \"target_mean\":\"-0.005\",\"target_std\":\"0.002\",\"offset_c\":\"0.0\",\"training\":\"{{}}\"}}",
        feats.join(",")
    );
    let mut header = format!("{{{meta},{}}}", entries.join(","));
    while (8 + header.len()) % 8 != 0 {
        header.push(' ');
    }
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

fn check_model(bytes: &[u8]) -> Result<(), TestCaseError> {
    match Model::from_bytes(bytes) {
        Ok(m) => {
            // A model that loads must predict without panicking. (The values may overflow to
            // inf: a corrupted data section can hold huge but finite weights, which load.)
            let k = m.n_features();
            prop_assert!((1..=5).contains(&k));
            let rows = 7;
            let feats: Vec<f32> = (0..rows * k).map(|i| (i as f32 * 0.37).sin()).collect();
            let mut out = vec![0.0f32; rows];
            m.predict_into(&feats, &mut out)
                .map_err(|e| TestCaseError::fail(e.to_string()))?;
        }
        Err(e) => err_message_ok(&e)?,
    }
    Ok(())
}

#[test]
fn hand_built_model_files_load() {
    for layers in [vec![5, 64, 32, 1], vec![5, 1], vec![3, 8, 1], vec![1, 1]] {
        let m = Model::from_bytes(&model_file(&layers, 1)).unwrap();
        assert_eq!(m.mlp.layers, layers);
    }
}

#[test]
fn fuzz_model_loader_arbitrary_bytes() {
    fuzz(
        "model/arbitrary-bytes",
        3000,
        prop::collection::vec(any::<u8>(), 0..512),
        |b| check_model(&b),
    );
}

#[test]
fn fuzz_model_loader_arbitrary_headers() {
    // A well-formed length prefix in front of arbitrary (JSON-ish) text: reaches the header
    // parser and the shape/offset checks instead of failing on the prefix.
    let json_tok = prop::sample::select(vec![
        "{",
        "}",
        "[",
        "]",
        ":",
        ",",
        "\"__metadata__\"",
        "\"layers.0.weight\"",
        "\"dtype\"",
        "\"F32\"",
        "\"F64\"",
        "\"shape\"",
        "\"data_offsets\"",
        "0",
        "4",
        "18446744073709551615",
        "4294967296",
        "[4294967296,4294967296]",
        "[0,4]",
        "\"format\"",
        "\"isotrack-model\"",
        "\"version\"",
        "\"1\"",
        "\"999\"",
        "\"layers\"",
        "\"[5,1]\"",
        "\"[1,1]\"",
        "-1",
        "1e400",
    ]);
    let strat = (
        prop::collection::vec(json_tok, 0..40),
        prop::collection::vec(any::<u8>(), 0..64),
    );
    fuzz("model/json-header", 3000, strat, |(toks, tail)| {
        let header = toks.concat();
        let mut b = (header.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&tail);
        check_model(&b)
    });
}

#[test]
fn fuzz_model_loader_mutated_valid_files() {
    let arch = prop::sample::select(vec![vec![5usize, 64, 32, 1], vec![5, 32, 1], vec![5, 1], vec![2, 4, 1]]);
    let strat = (arch, any::<u32>(), prop::collection::vec(mutation(), 1..5));
    fuzz("model/mutated-valid", 3000, strat, |(layers, seed, muts)| {
        let mut b = model_file(&layers, seed);
        // Most mutations should hit the header, where the structure is.
        let hlen = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize + 8;
        for m in &muts {
            let m = match m {
                Mutation::Flip(i, v) => Mutation::Flip(i % (hlen * 2), *v),
                Mutation::Set(i, v) => Mutation::Set(i % (hlen * 2), *v),
                other => other.clone(),
            };
            apply(&mut b, &m);
        }
        check_model(&b)
    });
}

#[test]
fn model_loader_rejects_huge_claims_without_allocating() {
    // Shapes whose element count overflows or dwarfs the data must be rejected quickly.
    for (shape, offs) in [
        ("[4294967296,4294967296]", "[0,4]"),
        ("[18446744073709551615,2]", "[0,8]"),
        ("[1000000000,1000000000]", "[0,18446744073709551615]"),
        ("[64,5]", "[0,1280000000000]"),
    ] {
        let header = format!(
            "{{\"__metadata__\":{{\"format\":\"isotrack-model\",\"version\":\"1\"}},\
             \"layers.0.weight\":{{\"dtype\":\"F32\",\"shape\":{shape},\"data_offsets\":{offs}}}}}"
        );
        let mut b = (header.len() as u64).to_le_bytes().to_vec();
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&[0u8; 8]);
        let t = Instant::now();
        assert!(Model::from_bytes(&b).is_err(), "{shape} {offs} accepted");
        assert!(t.elapsed() < Duration::from_millis(500));
    }
    // A header length beyond the file, and one beyond any sane size.
    for n in [u64::MAX, 1 << 40, 100] {
        let mut b = n.to_le_bytes().to_vec();
        b.extend_from_slice(b"{}");
        assert!(Model::from_bytes(&b).is_err());
    }
    // Layer sizes in the metadata that do not match tensors (and would be huge) are rejected.
    for meta_layers in ["5,999999999999,1", "5,18446744073709551615,1", "5,1,1", "", "-1"] {
        let b = model_file_with(&[5, 1], 3, Some(meta_layers));
        assert!(Model::from_bytes(&b).is_err(), "layers [{meta_layers}] accepted");
    }
}

// --- scenes whose lattice work is unbounded ---------------------------------------------

const TINY: &str = "name = \"tiny\"\nspacing = 0.04\n[domain]\nmin = [0.0, 0.0]\nmax = [1.0, 0.6]\n\
                    [[fluid]]\nrect = { min = [0.0, 0.0], max = [0.3, 0.4] }\n";

/// A small fluid in a huge box, a thin sliver with a huge bounding box, a 1e30 m box: each
/// must be rejected by `Scene::parse` (or build in bounded time), not hang `Simulation::new`
/// in the wall-band or fill loops.
#[test]
fn hostile_scenes_are_rejected_quickly() {
    let huge = TINY
        .replace("max = [1.0, 0.6]", "max = [1000.0, 1000.0]")
        .replace("spacing = 0.04", "spacing = 0.001")
        .replace("max = [0.3, 0.4]", "max = [0.05, 0.05]");
    let thin = TINY
        .replace("max = [1.0, 0.6]", "max = [1000.0, 1000.0]")
        .replace("spacing = 0.04", "spacing = 0.001")
        .replace(
            "rect = { min = [0.0, 0.0], max = [0.3, 0.4] }",
            "polygon = [[0.0, 0.0], [1000.0, 1000.0], [1000.0, 999.999]]",
        );
    let far = TINY.replace("max = [1.0, 0.6]", "max = [1e30, 1e30]");
    let obstacle = format!("{TINY}[[obstacle]]\npolygon = [[0.5, 0.0], [0.6, 0.0], [0.6, 1e12]]\n")
        .replace("max = [1.0, 0.6]", "max = [1.0, 1e12]");
    for (name, text) in [
        ("huge domain", huge),
        ("thin polygon", thin),
        ("1e30 domain", far),
        ("tall obstacle", obstacle),
    ] {
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            let r = Scene::parse(&text, None).map(|_| ());
            let _ = tx.send(r.map_err(|e| e.to_string()));
        });
        match rx.recv_timeout(Duration::from_secs(10)) {
            Ok(Err(msg)) => assert!(msg.starts_with("scene: "), "{name}: {msg}"),
            Ok(Ok(())) => {
                panic!("{name}: accepted; Simulation::new would loop over ~1e12 lattice cells")
            }
            Err(_) => panic!("{name}: Scene::parse hung"),
        }
    }
    // The built-in scenes at 10x their particle count stay within the guard.
    for s in SCENES {
        let d: f64 = Scene::parse(s, None).unwrap().params.d;
        Scene::parse(s, Some(d / 10f64.sqrt())).unwrap();
        Scene::parse(s, Some(d / 20.0)).unwrap();
    }
}

#[test]
fn model_loader_rejects_duplicate_features() {
    // `x, y, p, rho, x`: the Python reader refuses it; the native one must too.
    let mut b = model_file(&[5, 1], 1);
    let pat = b"\\\"N\\\"]";
    let i = b.windows(pat.len()).position(|w| w == pat).unwrap();
    b[i + 2] = b'x';
    let e = Model::from_bytes(&b).unwrap_err().to_string();
    assert!(e.contains("duplicate feature names"), "{e}");
}
