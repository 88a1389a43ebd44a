//! The `capture-solver` binary; see `capture-solver --help`.

fn main() -> std::process::ExitCode {
    match capture_solver::cli::run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
