//! Converts FG-NET `.pts` files (FG-NET markup order) into iBUG-68 `.pts` files that
//! `faceage age --landmarks` reads, through `read_fgnet_pts` (the tested table).
//!
//! `cargo run -p faceage --release --example fgnet_to_pts -- IN.pts OUT.pts [IN2.pts OUT2.pts ...]`
//!
//! Pairs on one command line so that the evaluation converts hundreds of files with
//! one process start.

use std::path::Path;
use std::process::ExitCode;

use faceage_formats::landmarks::{read_fgnet_pts, write_pts};

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() || !args.len().is_multiple_of(2) {
        eprintln!("usage: fgnet_to_pts IN.pts OUT.pts [IN2.pts OUT2.pts ...]");
        return ExitCode::from(2);
    }
    for pair in args.chunks(2) {
        let (input, output) = (Path::new(&pair[0]), Path::new(&pair[1]));
        let result = read_fgnet_pts(input, None).and_then(|points| write_pts(output, &points));
        if let Err(e) = result {
            eprintln!("fgnet_to_pts: {e}");
            return ExitCode::FAILURE;
        }
    }
    ExitCode::SUCCESS
}
