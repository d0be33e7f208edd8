//! The `surrogate` command-line tool.

fn main() {
    std::process::exit(surrogate::main());
}
