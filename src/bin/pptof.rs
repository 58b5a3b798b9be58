//! The `pptof` tool: thin; everything is in `pptof::cli`.

fn main() {
    std::process::exit(pptof::cli::main());
}
