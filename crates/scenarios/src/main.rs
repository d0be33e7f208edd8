//! The `surrogate` command-line tool.

fn main() {
    std::process::exit(scenarios::cli::main());
}
