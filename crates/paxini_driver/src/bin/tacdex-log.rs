fn main() {
    std::process::exit(paxini_driver::cli::main_with_args(std::env::args().collect()));
}
