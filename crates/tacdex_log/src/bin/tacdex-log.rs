fn main() {
    std::process::exit(tacdex_log::cli::main_with_args(std::env::args().collect()));
}
