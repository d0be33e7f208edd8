//! One Bellman backup of the exact and compatible tensor operators at 10⁶ and 10⁷ cells.
//!
//! The model is the case study's nominal proxy (v_A, s_A, v_S, s_S) with the variance
//! reading of its noise, 5 inputs, on grids shaped like the paper-size grid. Criterion reports
//! the time per backup with cells as the throughput unit; a summary line per case adds
//! ns per cell and GFlop/s (the operator's own flop count divided by the median of a few
//! timed backups). The in-place backup is timed, the path synthesis takes (the W refill
//! before each backup is inside the criterion timing, about 1 ns per cell; the summary line
//! excludes it). Run: `cargo bench -p abstraction --bench backup`. The `route/…` group times
//! one 10⁶-cell backup on the SIMD route in use (see [`routes`]).

use std::hint::black_box;
use std::time::Instant;

use abstraction::grid::{Grid, InputGrid};
use abstraction::memory::MemoryLimit;
use abstraction::model::FactoredModel;
use abstraction::tensor::{CompatibleOperator, ExactOperator, OperatorConfig};
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use gmdp_core::{AxisBox, BellmanOperator, ConstCellDelta, Par};
use nalgebra::DMatrix;

fn proxy(counts: &[usize]) -> FactoredModel {
    let domain = AxisBox::new(vec![0.0, 0.0, 0.75, 0.0], vec![3.0, 3.5, 3.75, 5.5]).unwrap();
    let grid = Grid::new(domain, counts.to_vec()).unwrap();
    let inputs =
        InputGrid::from_points(1, [-5.0, -2.5, 0.0, 2.5, 5.0].iter().map(|u| vec![*u]).collect())
            .unwrap();
    #[rustfmt::skip]
    let a = DMatrix::from_row_slice(4, 4, &[
        0.8, 0.0, 0.0, 0.0,
        0.5, 1.0, 0.0, 0.0,
        0.0, 0.0, 0.8, 0.0,
        0.0, 0.0, 0.5, 1.0,
    ]);
    let b = DMatrix::from_row_slice(4, 1, &[0.5, 0.0, 0.0, 0.0]);
    let sd = [0.2f64.sqrt(), 0.1f64.sqrt(), 0.2f64.sqrt(), 0.1f64.sqrt()];
    FactoredModel::from_linear(grid, inputs, &a, &b, None, &sd).unwrap()
}

/// 10⁶ and 10⁷ cells shaped like the paper grid, and a 10⁷-cell slab with the paper grid's
/// agent axes (125 × 105) to show the kernel efficiency at the real per-axis sizes.
const SHAPES: [(&str, [usize; 4]); 3] = [
    ("1e6", [24, 28, 24, 62]),
    ("1e7", [40, 48, 40, 130]),
    ("1e7-paper-agent", [125, 105, 20, 40]),
];

fn run_case(c: &mut Criterion, name: &str, op: &dyn BellmanOperator, flops: f64) {
    let n = op.n_states();
    let w0: Vec<f64> = (0..n).map(|i| (i % 97) as f64 / 97.0).collect();
    let mut w = w0.clone();
    let mut a = vec![0u16; n];
    let delta = ConstCellDelta(0.01);
    let mut group = c.benchmark_group("backup");
    group.sample_size(10);
    group.throughput(Throughput::Elements(n as u64));
    group.bench_function(BenchmarkId::new(name, n), |bench| {
        bench.iter(|| {
            w.copy_from_slice(&w0);
            op.backup_in_place(&mut w, 0.0, &delta, Par::Rayon, Some(&mut a));
            black_box(&w);
        })
    });
    group.finish();
    let mut times = Vec::new();
    for _ in 0..5 {
        w.copy_from_slice(&w0);
        let t = Instant::now();
        op.backup_in_place(&mut w, 0.0, &delta, Par::Rayon, Some(&mut a));
        times.push(t.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "summary {name} cells {n} threads {}: median {:.4} s, {:.2} ns/cell, {:.2} GFlop/s ({:.3e} flop/backup)",
            rayon::current_num_threads(),
            med,
            med * 1e9 / n as f64,
            flops / med / 1e9,
            flops
        );
    }
}

fn backups(c: &mut Criterion) {
    for (label, counts) in SHAPES {
        let cfg = OperatorConfig::with_limit(MemoryLimit::gib(8.0));
        let exact = ExactOperator::new(proxy(&counts), &cfg).unwrap();
        let flops = exact.flops_per_backup();
        run_case(c, &format!("exact/{label}"), &exact, flops);
        let compat = CompatibleOperator::new(proxy(&counts), 1e-6, &cfg).unwrap();
        let flops = compat.flops_per_backup();
        run_case(c, &format!("compatible/{label}"), &compat, flops);
    }
}

/// One backup of each operator at 10⁶ cells on the vector route in use, named with it
/// (`route/<level>/…`): `cargo xtask bench` runs this group once per route the CPU has,
/// narrowing it with `SURROGATE_NO_AVX512` / `SURROGATE_NO_AVX2` (the routes are chosen
/// once per process), e.g. `SURROGATE_NO_AVX2=1 SURROGATE_NO_AVX512=1 cargo bench -p
/// abstraction --bench backup -- route/`.
fn routes(c: &mut Criterion) {
    let level = gmdp_core::simd::level().as_str();
    let (label, counts) = SHAPES[0];
    let cfg = OperatorConfig::with_limit(MemoryLimit::gib(8.0));
    let exact = ExactOperator::new(proxy(&counts), &cfg).unwrap();
    run_case(c, &format!("route/{level}/exact/{label}"), &exact, exact.flops_per_backup());
    let compat = CompatibleOperator::new(proxy(&counts), 1e-6, &cfg).unwrap();
    run_case(c, &format!("route/{level}/compatible/{label}"), &compat, compat.flops_per_backup());
}

criterion_group!(benches, backups, routes);
criterion_main!(benches);
