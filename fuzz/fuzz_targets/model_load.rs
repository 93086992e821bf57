//! Model::from_bytes on arbitrary bytes: never panics, never allocates what a header claims;
//! a model that loads predicts on a small batch. Seed corpus: fuzz/corpus/model_load.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = isotrack_core::Model::from_bytes(data) {
        let k = m.n_features();
        let x: Vec<f32> = (0..3 * k).map(|i| i as f32 * 0.25).collect();
        let mut out = vec![0.0f32; 3];
        m.predict_into(&x, &mut out).unwrap();
    }
});
