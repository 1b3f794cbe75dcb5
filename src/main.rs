//! The `rigtransfer` binary: parses arguments and hands over to [`rigtransfer::cli`].

use clap::Parser as _;

fn main() {
    let cli = rigtransfer::cli::Cli::parse();
    std::process::exit(rigtransfer::cli::main_with_args(cli));
}
