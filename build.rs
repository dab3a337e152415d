//! Embeds the default completion model: the distilled student when `models/lite-student.*`
//! exists, else the teacher `models/lite-teacher.*`, else none (then `complete` needs --model);
//! and the default refiner: `models/lite-refiner-anchored.*`, else `models/lite-refiner.*`.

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
    let embed = |constant: &str, found: Option<&str>| match found {
        Some(name) => format!(
            "pub const {constant}: Option<(&str, &[u8], &str)> = Some((\"{name}\", include_bytes!(\"{root}/models/{name}.safetensors\"), include_str!(\"{root}/models/{name}.json\")));\n"
        ),
        None => format!("pub const {constant}: Option<(&str, &[u8], &str)> = None;\n"),
    };
    code.push_str(&embed("DEFAULT_MODEL", found));
    // The refiner trained on the default input (the scan's points plus the diffusion's where
    // the scan has none) when it exists, else the one trained on the diffusion output alone.
    let refiners = ["lite-refiner-anchored", "lite-refiner"];
    for name in refiners {
        for ext in ["safetensors", "json"] {
            println!("cargo:rerun-if-changed=models/{name}.{ext}");
        }
    }
    let refiner = refiners.into_iter().find(|name| {
        ["safetensors", "json"].iter().all(|ext| {
            Path::new(&root)
                .join(format!("models/{name}.{ext}"))
                .is_file()
        })
    });
    code.push_str(&embed("DEFAULT_REFINER", refiner));
    // The occupancy stage's network, when shipped.
    let occupancy = "lite-occupancy";
    for ext in ["safetensors", "json"] {
        println!("cargo:rerun-if-changed=models/{occupancy}.{ext}");
    }
    let has_occupancy = ["safetensors", "json"].iter().all(|ext| {
        Path::new(&root)
            .join(format!("models/{occupancy}.{ext}"))
            .is_file()
    });
    code.push_str(&embed(
        "DEFAULT_OCCUPANCY",
        has_occupancy.then_some(occupancy),
    ));
    std::fs::write(Path::new(&out).join("default_model.rs"), code).expect("write default_model.rs");
}
