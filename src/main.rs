//! The `omnipilot` command line: parse flags, resolve them into typed options, call the
//! library, print the error chain and return an exit code. All of that lives in the
//! library's `cli` module; this binary only calls it.

fn main() -> std::process::ExitCode {
    omnipilot::cli::main()
}
