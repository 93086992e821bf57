//! Scene::parse on arbitrary bytes (lossy UTF-8): never panics. Seed corpus: the built-in
//! scenes (fuzz/corpus/scene_parse, copied from python/isotrack/scenes).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    if let Ok(scene) = isotrack_core::Scene::parse(&text, None) {
        let p = &scene.params;
        assert!(p.d.is_finite() && p.d > 0.0 && p.h > 0.0 && p.k > 0.0);
    }
});
