//! Embeds the default completion model: the distilled student when `models/lite-student.*`
//! exists, else the teacher `models/lite-teacher.*`, else none (then `complete` needs --model).

use std::path::Path;

fn main() {
    let out = std::env::var("OUT_DIR").expect("OUT_DIR");
    let root = std::env::var("CARGO_MANIFEST_DIR").expect("CARGO_MANIFEST_DIR");
    println!("cargo:rerun-if-changed=models");
    let mut code =
        String::from("/// (name, weights, sidecar JSON) of the model compiled into this binary.\n");
    let found = ["lite-student", "lite-teacher"].into_iter().find(|name| {
        let dir = Path::new(&root).join("models");
        dir.join(format!("{name}.safetensors")).is_file()
            && dir.join(format!("{name}.json")).is_file()
    });
    for name in ["lite-student", "lite-teacher"] {
        for ext in ["safetensors", "json"] {
            println!("cargo:rerun-if-changed=models/{name}.{ext}");
        }
    }
    match found {
        Some(name) => code.push_str(&format!(
            "pub const DEFAULT_MODEL: Option<(&str, &[u8], &str)> = Some((\"{name}\", include_bytes!(\"{root}/models/{name}.safetensors\"), include_str!(\"{root}/models/{name}.json\")));\n"
        )),
        None => code.push_str("pub const DEFAULT_MODEL: Option<(&str, &[u8], &str)> = None;\n"),
    }
    std::fs::write(Path::new(&out).join("default_model.rs"), code).expect("write default_model.rs");
}
