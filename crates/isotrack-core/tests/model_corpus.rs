//! The shared model-file corpus (`tests/model_corpus/`, written by
//! `scripts/make_model_corpus.py`): `ModelFile::parse` accepts exactly the files
//! `expected.json` marks null and refuses the others with the expected message. The Python
//! reader is checked on the same files by `tests/test_model_corpus.py`.

use isotrack_core::model::ModelFile;
use isotrack_core::Model;
use std::collections::BTreeMap;
use std::path::PathBuf;

fn corpus() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/model_corpus")
}

#[test]
fn every_corpus_file_is_accepted_or_refused_as_expected() {
    let text = std::fs::read_to_string(corpus().join("expected.json")).unwrap();
    let expected: BTreeMap<String, Option<String>> = serde_json::from_str(&text).unwrap();
    assert!(expected.len() >= 30, "corpus has only {} files", expected.len());
    let mut wrong = Vec::new();
    for (name, want) in &expected {
        let bytes = std::fs::read(corpus().join(name)).unwrap();
        match (ModelFile::parse(&bytes), want) {
            (Ok(_), None) => {}
            (Err(e), Some(msg)) if e.to_string().contains(msg.as_str()) => {}
            (got, want) => wrong.push(format!("{name}: got {:?}, want {want:?}", got.map(|f| f.arch))),
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn native_inference_takes_the_accepted_mlps_and_refuses_the_lstm() {
    for name in ["good_proposed", "good_linear", "good_no_training", "good_surface"] {
        let bytes = std::fs::read(corpus().join(format!("{name}.safetensors"))).unwrap();
        let m = Model::from_bytes(&bytes).unwrap();
        let mut out = vec![0.0f32; 1];
        m.predict_into(&vec![1.0; m.n_features()], &mut out).unwrap();
        assert!(out[0].is_finite(), "{name}");
    }
    let bytes = std::fs::read(corpus().join("good_lstm.safetensors")).unwrap();
    let e = Model::from_bytes(&bytes).unwrap_err().to_string();
    assert!(e.contains("PyTorch only"), "{e}");
}
