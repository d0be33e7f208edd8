//! Prints the machine roofline as one JSON object (used by `cargo xtask bench`).

fn main() {
    let threads = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    let fma1 = benches::roofline::peak_fma_gflops(1);
    let fma = benches::roofline::peak_fma_gflops(threads);
    let triad = benches::roofline::stream_triad_gbs(threads, 512);
    let copy = benches::roofline::copy_gbs(512);
    #[allow(clippy::print_stdout)]
    {
        println!(
            "{{\"threads\":{threads},\"peak_fma_gflops_1t\":{fma1:.2},\"peak_fma_gflops\":{fma:.2},\"stream_triad_gbs\":{triad:.2},\"copy_gbs_1t\":{copy:.2}}}"
        );
    }
}
