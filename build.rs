//! Compiles `proto/posebridge/v1/*.proto` with the vendored protoc (no system protoc
//! needed) and emits the descriptor set that server reflection serves.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let protoc = protoc_bin_vendored::protoc_bin_path()?;
    std::env::set_var("PROTOC", protoc);
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR")?);
    let protos = [
        "proto/posebridge/v1/common.proto",
        "proto/posebridge/v1/inference.proto",
        "proto/posebridge/v1/teleop.proto",
    ];
    tonic_prost_build::configure()
        .file_descriptor_set_path(out.join("posebridge_descriptor.bin"))
        .compile_protos(&protos, &["proto"])?;
    for p in protos {
        println!("cargo:rerun-if-changed={p}");
    }
    Ok(())
}
