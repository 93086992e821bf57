//! Generates include/isotrack.h with cbindgen. The header is committed; it is rewritten only
//! when its content changes, so a stale committed header shows up in `git diff`.

use std::path::PathBuf;

fn main() {
    let dir = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap());
    println!("cargo:rerun-if-changed=src/lib.rs");
    println!("cargo:rerun-if-changed=cbindgen.toml");
    println!("cargo:rerun-if-changed=build.rs");
    let config = cbindgen::Config::from_file(dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let bindings = match cbindgen::Builder::new().with_crate(&dir).with_config(config).generate() {
        Ok(b) => b,
        Err(e) => {
            // Never fail the library build over the header: keep the committed one.
            println!("cargo:warning=cbindgen could not generate include/isotrack.h: {e}");
            return;
        }
    };
    let out = dir.join("include").join("isotrack.h");
    let mut buf = Vec::new();
    bindings.write(&mut buf);
    if std::fs::read(&out).ok().as_deref() != Some(&buf[..]) {
        std::fs::create_dir_all(out.parent().unwrap()).unwrap();
        std::fs::write(&out, &buf).expect("write include/isotrack.h");
    }
}
