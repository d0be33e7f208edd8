//! Tests of the tensor operators against the explicit (sparse) abstraction, and of their
//! in-place, sequential and parallel forms against each other.

use gmdp_core::{BellmanOperator, CellDelta, InputId, Par, StateId};

use super::{CompatibleOperator, ExactOperator, OperatorConfig};
use crate::error::AbstractionError;
use crate::grid::{Grid, InputGrid};
use crate::kernel::GriddingMode;
use crate::memory::MemoryLimit;
use crate::model::AxisDynamics;
use crate::model::FactoredModel;
use crate::sparse::build_sparse;
use gmdp_core::{AxisBox, FiniteMdp, TableCellDelta};
use proptest::prelude::*;

/// A random factored model whose input-dependent group is a prefix `0..g`.
pub(crate) fn arb_model() -> impl Strategy<Value = FactoredModel> {
    (2usize..=3, 0usize..=3, 1usize..=3)
        .prop_flat_map(|(d, g, n_u)| {
            let g = g.min(d);
            (
                proptest::collection::vec(2usize..=6, d),
                proptest::collection::vec((-1.0f64..1.0, 0.5f64..3.0), d),
                proptest::collection::vec(
                    (
                        -1.2f64..1.2,
                        0.0f64..1.0,
                        -1.0f64..1.0,
                        -0.5f64..0.5,
                        0.03f64..0.6,
                        -1.0f64..1.0,
                    ),
                    d,
                ),
                proptest::collection::vec(-1.0f64..1.0, n_u),
                Just(g),
            )
        })
        .prop_map(|(counts, boxes, axes, inputs, g)| {
            let d = counts.len();
            let lower: Vec<f64> = boxes.iter().map(|b| b.0).collect();
            let upper: Vec<f64> = boxes.iter().map(|b| b.0 + b.1).collect();
            let grid = Grid::new(AxisBox::new(lower, upper).unwrap(), counts).unwrap();
            let inputs =
                InputGrid::from_points(1, inputs.into_iter().map(|u| vec![u]).collect()).unwrap();
            let axes = (0..d)
                .map(|i| {
                    let (a, pick, ap, c, sd_frac, b) = axes[i];
                    // Parents stay within the group of the axis.
                    let group: Vec<usize> = (0..i).filter(|&p| (p < g) == (i < g)).collect();
                    let parent = if group.is_empty() || pick < 0.3 {
                        None
                    } else {
                        Some((group[(pick * group.len() as f64) as usize % group.len()], ap))
                    };
                    AxisDynamics {
                        self_coeff: a,
                        parent,
                        input_coeffs: vec![if i < g { b } else { 0.0 }],
                        offset: c,
                        std_dev: sd_frac * grid.domain().width(i),
                    }
                })
                .collect();
            FactoredModel::new(grid, inputs, axes).unwrap()
        })
}

pub(crate) fn pseudo(i: usize, salt: u64) -> f64 {
    let mut x = (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt;
    x ^= x >> 31;
    x = x.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x ^= x >> 29;
    (x % 10_000) as f64 / 10_000.0
}

fn compare(op: &dyn BellmanOperator, oracle: &FiniteMdp, salt: u64) {
    let n = op.n_states();
    // A constant δ takes the operators' constant-δ paths.
    let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt ^ 11)).collect();
    let c = gmdp_core::ConstCellDelta(0.03);
    for w_out in [0.0, 1.0] {
        let (mut v1, mut v2, mut v3) = (vec![0.0; n], vec![0.0; n], w.clone());
        let (mut a2, mut a3) = (vec![0u16; n], vec![0u16; n]);
        oracle.backup(&mut w.clone(), w_out, &c, Par::Seq, &mut v1, None);
        op.backup(&mut w.clone(), w_out, &c, Par::Seq, &mut v2, Some(&mut a2));
        op.backup_in_place(&mut v3, w_out, &c, Par::Rayon, Some(&mut a3));
        assert_eq!(v2, v3, "in place (parallel) equals backup bitwise");
        assert_eq!(a2, a3);
        for s in 0..n {
            assert!((v1[s] - v2[s]).abs() <= 1e-12, "const δ, cell {s}: {} vs {}", v1[s], v2[s]);
        }
    }
    let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt)).collect();
    let per_state: Vec<f64> = (0..n).map(|i| 0.05 * pseudo(i, salt ^ 7)).collect();
    let per_input: Vec<f64> = (0..op.n_inputs()).map(|u| 0.02 * u as f64).collect();
    let delta = TableCellDelta::new(per_state, per_input).unwrap();
    for w_out in [0.0, 1.0] {
        let (mut v1, mut v2, mut v3) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let (mut a1, mut a2) = (vec![0u16; n], vec![0u16; n]);
        oracle.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v1, None);
        op.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v2, Some(&mut a1));
        op.backup(&mut w.clone(), w_out, &delta, Par::Rayon, &mut v3, Some(&mut a2));
        assert_eq!(v2, v3, "sequential equals parallel bitwise");
        assert_eq!(a1, a2);
        for s in 0..n {
            assert!(
                (v1[s] - v2[s]).abs() <= 1e-12,
                "cell {s}: oracle {} operator {}",
                v1[s],
                v2[s]
            );
            // The operator's argmax attains the maximum (ties may pick either index).
            let e = oracle.expectation(&w, w_out, StateId::new(s), InputId::new(a1[s] as usize))
                - delta.delta(StateId::new(s), InputId::new(a1[s] as usize));
            assert!((e - v1[s]).abs() <= 1e-12);
            let e2 = op.expectation(&w, w_out, StateId::new(s), InputId::new(a1[s] as usize))
                - delta.delta(StateId::new(s), InputId::new(a1[s] as usize));
            assert!((e2 - v1[s]).abs() <= 1e-12);
        }
    }
}

/// The in-place backup equals the two-buffer one bitwise (values and argmax), for
/// [`Par::Seq`] and [`Par::Rayon`].
fn compare_in_place(op: &dyn BellmanOperator, salt: u64) {
    let n = op.n_states();
    let w: Vec<f64> = (0..n).map(|i| pseudo(i, salt)).collect();
    let per_state: Vec<f64> = (0..n).map(|i| 0.05 * pseudo(i, salt ^ 3)).collect();
    let per_input: Vec<f64> = (0..op.n_inputs()).map(|u| 0.01 * u as f64).collect();
    let delta = TableCellDelta::new(per_state, per_input).unwrap();
    for w_out in [0.0, 1.0] {
        let mut v = vec![0.0; n];
        let mut a = vec![0u16; n];
        op.backup(&mut w.clone(), w_out, &delta, Par::Seq, &mut v, Some(&mut a));
        for par in [Par::Seq, Par::Rayon] {
            let mut wi = w.clone();
            let mut ai = vec![0u16; n];
            op.backup_in_place(&mut wi, w_out, &delta, par, Some(&mut ai));
            assert_eq!(wi, v, "in place equals backup bitwise ({par:?})");
            assert_eq!(ai, a);
            // The byte argmax (the operator's own route or the default's narrowing): the
            // same values and the same maximisers.
            let mut wn = w.clone();
            let mut an = vec![0u8; n];
            op.backup_in_place_narrow(&mut wn, w_out, &delta, par, &mut an);
            assert_eq!(wn, v, "byte-argmax backup equals backup bitwise ({par:?})");
            assert_eq!(an.iter().map(|&x| u16::from(x)).collect::<Vec<_>>(), a);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// In-place backups (which save the synthesis one value array) equal the two-buffer
    /// backups bitwise, and the tensor operators do them without a state-sized buffer.
    #[test]
    fn in_place_equals_backup(model in arb_model(), salt in 0u64..1000) {
        let cfg = OperatorConfig { memory_limit: MemoryLimit::UNLIMITED, block_width: 1 + (salt as usize % 5) };
        let compat = CompatibleOperator::new(model.clone(), 1e-6, &cfg).unwrap();
        prop_assert!(compat.in_place_is_free());
        compare_in_place(&compat, salt);
        let exact = ExactOperator::new(model, &cfg).unwrap();
        prop_assert!(exact.in_place_is_free());
        prop_assert!(exact.narrow_argmax_is_free());
        compare_in_place(&exact, salt);
    }

    /// The exact operator equals the explicit CSR abstraction (max abs difference ≤ 1e-12).
    #[test]
    fn exact_equals_sparse(model in arb_model(), salt in 0u64..1000) {
        let oracle = build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
        let cfg = OperatorConfig { memory_limit: MemoryLimit::UNLIMITED, block_width: 1 + (salt as usize % 5) };
        let op = ExactOperator::new(model, &cfg).unwrap();
        compare(&op, &oracle, salt);
    }

    /// The compatible operator equals the explicit CSR abstraction of the same semantics.
    #[test]
    fn compatible_equals_sparse(model in arb_model(), salt in 0u64..1000, tol in prop_oneof![Just(0.0), Just(1e-6), Just(1e-2)]) {
        let mode = GriddingMode::Compatible { tolerance: tol };
        let oracle = build_sparse(&model, mode, 0.0, MemoryLimit::UNLIMITED).unwrap();
        let op = CompatibleOperator::new(model, tol, &OperatorConfig::with_limit(MemoryLimit::UNLIMITED)).unwrap();
        compare(&op, &oracle, salt);
    }

    /// Rows are sub-probabilities whose sum is one minus the mass leaving the grid.
    #[test]
    fn exact_row_sums_equal_one_minus_lost_mass(model in arb_model()) {
        let oracle = build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
        let grid = model.grid().clone();
        let mut multi = vec![0; grid.dim()];
        let mut mean = vec![0.0; grid.dim()];
        for s in 0..grid.n_cells() {
            grid.multi_index(StateId::new(s), &mut multi);
            for u in 0..model.n_inputs() {
                model.mean(&multi, u, &mut mean);
                let inside: f64 = (0..grid.dim())
                    .map(|a| {
                        let (lo, hi) = grid.domain().interval(a);
                        gmdp_core::normal::normal_interval(mean[a], model.axes()[a].std_dev, lo, hi)
                    })
                    .product();
                let sum = oracle.row_sum(StateId::new(s), InputId::new(u));
                prop_assert!(sum <= 1.0);
                // Relative rounding slack, plus the smallest normal number: below it (masses of
                // 1e-323 far from the grid) f64 has no relative precision left.
                prop_assert!(
                    sum <= inside * (1.0 + 1e-13) + f64::MIN_POSITIVE,
                    "row sum {:e} > inside {:e}", sum, inside
                );
                prop_assert!((sum - inside).abs() <= 1e-11, "row sum {} vs 1 − lost {}", sum, inside);
            }
        }
        // The matrix-free backup of W ≡ 1 with w_outside = 0 is the largest row sum.
        let op = ExactOperator::new(model, &OperatorConfig::with_limit(MemoryLimit::UNLIMITED)).unwrap();
        let n = grid.n_cells();
        let mut v = vec![0.0; n];
        op.backup(&mut vec![1.0; n], 0.0, &gmdp_core::ConstCellDelta(0.0), Par::Seq, &mut v, None);
        for s in 0..n {
            let best = (0..op.n_inputs()).map(|u| oracle.row_sum(StateId::new(s), InputId::new(u))).fold(0.0, f64::max);
            prop_assert!((v[s] - best).abs() <= 1e-12);
        }
    }
}

/// Cell masses of the exact kernel agree with a seeded Monte Carlo of `x⁺ = f(x̂, û) + w`.
#[test]
fn exact_masses_agree_with_monte_carlo() {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    let grid =
        Grid::new(AxisBox::new(vec![0.0, 0.0], vec![3.0, 3.5]).unwrap(), vec![6, 7]).unwrap();
    let inputs = InputGrid::from_points(1, vec![vec![-1.0], vec![2.0]]).unwrap();
    let axes = vec![
        AxisDynamics {
            self_coeff: 0.8,
            parent: None,
            input_coeffs: vec![0.5],
            offset: 0.0,
            std_dev: 0.45,
        },
        AxisDynamics {
            self_coeff: 1.0,
            parent: Some((0, 0.5)),
            input_coeffs: vec![0.0],
            offset: 0.0,
            std_dev: 0.3,
        },
    ];
    let model = FactoredModel::new(grid.clone(), inputs, axes).unwrap();
    let oracle = build_sparse(&model, GriddingMode::Exact, 0.0, MemoryLimit::UNLIMITED).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let samples = 200_000;
    for (cell, u) in [(0usize, 1usize), (17, 0), (41, 1)] {
        let mut multi = [0; 2];
        grid.multi_index(StateId::new(cell), &mut multi);
        let mut mean = [0.0; 2];
        model.mean(&multi, u, &mut mean);
        let mut counts = vec![0u64; grid.n_cells()];
        for _ in 0..samples {
            let x = [
                mean[0] + 0.45 * gmdp_core::normal::sample_std_normal(&mut rng),
                mean[1] + 0.3 * gmdp_core::normal::sample_std_normal(&mut rng),
            ];
            if let Some(s) = gmdp_core::CellLocator::containing_cell(&grid, &x) {
                counts[s.index()] += 1;
            }
        }
        let (cols, probs) = oracle.row(StateId::new(cell), InputId::new(u));
        let mut p_of = vec![0.0; grid.n_cells()];
        for (c, p) in cols.iter().zip(probs) {
            p_of[*c as usize] = *p;
        }
        for s in 0..grid.n_cells() {
            let freq = counts[s] as f64 / samples as f64;
            let p = p_of[s];
            let se = (p * (1.0 - p) / samples as f64).sqrt();
            assert!((freq - p).abs() <= 5.0 * se + 1e-4, "cell {cell} → {s}: MC {freq} vs {p}");
        }
    }
}

#[test]
fn memory_limit_refuses_before_allocating() {
    // 2^31 cells would need far more than 1 MiB of scratch; the check happens first.
    let grid = Grid::new(AxisBox::new(vec![0.0; 3], vec![1.0; 3]).unwrap(), vec![1024, 1024, 2048])
        .unwrap();
    let inputs = InputGrid::from_points(1, vec![vec![0.0], vec![1.0]]).unwrap();
    let axes = (0..3)
        .map(|i| AxisDynamics {
            self_coeff: 1.0,
            parent: None,
            input_coeffs: vec![if i == 0 { 0.1 } else { 0.0 }],
            offset: 0.0,
            std_dev: 0.1,
        })
        .collect();
    let model = FactoredModel::new(grid, inputs, axes).unwrap();
    let cfg = OperatorConfig::with_limit(MemoryLimit { bytes: 1 << 20 });
    let e = ExactOperator::new(model.clone(), &cfg).err().unwrap();
    assert!(matches!(e, AbstractionError::MemoryLimit { limit_bytes: 1048576, .. }), "{e}");
    assert!(CompatibleOperator::new(model, 1e-6, &cfg).is_err());
}

#[test]
fn structure_errors_name_the_axes() {
    // Axis 1 depends on the input but axis 0 does not: the group {1} is not a prefix.
    let grid = Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![3, 3]).unwrap();
    let inputs = InputGrid::from_points(1, vec![vec![0.0], vec![1.0]]).unwrap();
    let axes = vec![
        AxisDynamics {
            self_coeff: 1.0,
            parent: None,
            input_coeffs: vec![0.0],
            offset: 0.0,
            std_dev: 0.1,
        },
        AxisDynamics {
            self_coeff: 1.0,
            parent: None,
            input_coeffs: vec![0.3],
            offset: 0.0,
            std_dev: 0.1,
        },
    ];
    let model = FactoredModel::new(grid, inputs, axes).unwrap();
    let e = ExactOperator::new(model.clone(), &OperatorConfig::with_limit(MemoryLimit::UNLIMITED))
        .err()
        .unwrap();
    assert!(e.to_string().contains("[1]"), "{e}");
    // The compatible operator needs no grouping: without it, it gathers cell by cell,
    // still equal to the explicit abstraction, and its in-place form copies.
    let op = CompatibleOperator::new(
        model.clone(),
        1e-6,
        &OperatorConfig::with_limit(MemoryLimit::UNLIMITED),
    )
    .unwrap();
    assert!(!op.in_place_is_free());
    let oracle =
        build_sparse(&model, GriddingMode::COMPATIBLE_DEFAULT, 0.0, MemoryLimit::UNLIMITED)
            .unwrap();
    compare(&op, &oracle, 5);
    compare_in_place(&op, 5);
}

/// A column count one above a multiple of the gather's block width leaves a last column
/// block of one column beside others: its gather must write its own cells only (the
/// one-column shortcut is for a single block covering the tensor), with a constant δ
/// (the shortcut's case) and a per-cell δ.
#[test]
fn a_last_block_of_one_column_gathers_its_own_cells() {
    for cols in [17usize, 33] {
        let grid =
            Grid::new(AxisBox::new(vec![0.0; 2], vec![1.0; 2]).unwrap(), vec![3, cols]).unwrap();
        let inputs = InputGrid::from_points(1, vec![vec![-1.0], vec![1.0]]).unwrap();
        let axes = vec![
            AxisDynamics {
                self_coeff: 0.9,
                parent: None,
                input_coeffs: vec![0.2],
                offset: 0.05,
                std_dev: 0.2,
            },
            AxisDynamics {
                self_coeff: 0.8,
                parent: None,
                input_coeffs: vec![0.0],
                offset: 0.1,
                std_dev: 0.15,
            },
        ];
        let model = FactoredModel::new(grid, inputs, axes).unwrap();
        let cfg = OperatorConfig::with_limit(MemoryLimit::UNLIMITED);
        let op = CompatibleOperator::new(model.clone(), 1e-6, &cfg).unwrap();
        assert!(op.in_place_is_free(), "the separable gather runs");
        let oracle =
            build_sparse(&model, GriddingMode::COMPATIBLE_DEFAULT, 0.0, MemoryLimit::UNLIMITED)
                .unwrap();
        compare(&op, &oracle, cols as u64);
        compare_in_place(&op, cols as u64);
    }
}

/// Random f64 values for the route tests: mostly in [−1, 1], with exact ties, ±0, ±∞ and
/// NaN mixed in.
fn route_values(n: usize, seed: u64) -> Vec<f64> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..n)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            match x % 41 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => f64::NEG_INFINITY,
                3 => 0.0,
                4 => -0.0,
                5..=9 => 0.5,
                _ => (x >> 11) as f64 / (1u64 << 52) as f64 - 1.0,
            }
        })
        .collect()
}

fn bits(x: &[f64]) -> Vec<u64> {
    x.iter().map(|v| v.to_bits()).collect()
}

/// Every vector route of the folds and gathers the CPU runs (AVX2+FMA, AVX-512) gives the
/// bits of its portable twin on random inputs (with ties, ±0, ±∞ and NaN), on every length
/// remainder; the test names the routes it ran and the ones it skipped.
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
#[test]
fn fold_and_gather_routes_equal_their_portable_twins_bitwise() {
    use super::kernels::{Delta, Lane, fold_portable, gather_fold_portable, gather_portable};
    use gmdp_core::ArgmaxIndex;
    use gmdp_core::simd::{self, SimdLevel};
    let (ran, skipped) = simd::route_report();
    eprintln!("fold/gather routes run: {ran:?}; skipped (CPU lacks them): {skipped:?}");
    let mut compared = [0usize; 3];
    for (case, n) in
        [0usize, 1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 31, 64, 100, 257].into_iter().enumerate()
    {
        let seed = case as u64 * 7 + 1;
        let e = route_values(n, seed);
        let d = route_values(n, seed + 1);
        let best0 = route_values(n, seed + 2);
        let arg0: Vec<ArgmaxIndex> = (0..n).map(|i| (i * 31 % 7) as ArgmaxIndex).collect();
        let g = route_values(2 * n + 1, seed + 3);
        let idx: Vec<u32> = (0..n).map(|i| ((i * 7919 + case) % (2 * n + 1)) as u32).collect();
        for (w_outside, dc) in [(0.0, 0.01), (1.0, 0.25), (0.5, f64::NAN)] {
            let u: ArgmaxIndex = 3;
            // Portable results.
            let (mut pb, mut pa) = (best0.clone(), arg0.clone());
            fold_portable(&e, w_outside, Delta::PerCell(&d), u, &mut pb, &mut pa);
            let (mut cb, mut ca) = (best0.clone(), arg0.clone());
            fold_portable(&e, w_outside, Delta::Const(dc), u, &mut cb, &mut ca);
            let mut go = vec![0.0; n];
            gather_portable(&g, &idx, &mut go);
            let (mut fb, mut fa) = (best0.clone(), arg0.clone());
            gather_fold_portable(&g, &idx, w_outside, dc, u, &mut fb, Some(&mut fa));
            let mut fb2 = best0.clone();
            gather_fold_portable(&g, &idx, w_outside, dc, u, &mut fb2, None);
            for (li, level) in [SimdLevel::Avx2Fma, SimdLevel::Avx512].into_iter().enumerate() {
                let (mut b, mut a) = (best0.clone(), arg0.clone());
                if !f64::fold_on(level, &e, w_outside, Delta::PerCell(&d), u, &mut b, &mut a) {
                    assert!(!simd::cpu_supports(level), "{level:?} supported but not run");
                    continue;
                }
                assert_eq!((bits(&b), &a), (bits(&pb), &pa), "{level:?} fold n={n}");
                let (mut b, mut a) = (best0.clone(), arg0.clone());
                assert!(f64::fold_on(level, &e, w_outside, Delta::Const(dc), u, &mut b, &mut a));
                assert_eq!((bits(&b), &a), (bits(&cb), &ca), "{level:?} fold const n={n}");
                let mut o = vec![0.0; n];
                assert!(f64::gather_on(level, &g, &idx, &mut o));
                assert_eq!(bits(&o), bits(&go), "{level:?} gather n={n}");
                let (mut b, mut a) = (best0.clone(), arg0.clone());
                assert!(f64::gather_fold_on(
                    level,
                    &g,
                    &idx,
                    w_outside,
                    dc,
                    u,
                    &mut b,
                    Some(&mut a)
                ));
                assert_eq!((bits(&b), &a), (bits(&fb), &fa), "{level:?} gather fold n={n}");
                let mut b = best0.clone();
                assert!(f64::gather_fold_on(level, &g, &idx, w_outside, dc, u, &mut b, None));
                assert_eq!(bits(&b), bits(&fb2), "{level:?} gather fold, no argmax, n={n}");
                compared[li + 1] += 1;
            }
            compared[0] += 1;
        }
    }
    // Each supported route compared on every case: the test cannot pass vacuously there.
    for (li, level) in [SimdLevel::Avx2Fma, SimdLevel::Avx512].into_iter().enumerate() {
        if simd::cpu_supports(level) {
            assert_eq!(compared[li + 1], compared[0], "{level:?}");
        }
    }
    eprintln!("fold/gather: {compared:?} cases compared (portable, AVX2+FMA, AVX-512)");
}

/// `max(0, min(1, v))`: the clip synthesis applies to a backup's output.
fn clip(v: f64) -> f64 {
    if v > 0.0 { v.min(1.0) } else { 0.0 }
}

/// One f32 backup against the f64 backup of the same f32 values: the lower bound
/// (`w_outside = 0`) never above, the upper bound (`w_outside = 1`) never below, after the
/// clip, by more than `slack` (the f64 route's own rounding, ≤ 10⁻¹² on these sizes); no NaN.
/// Returns the largest gap `|v₆₄ − v₃₂|` seen.
fn compare_f32(
    op32: &dyn BellmanOperator<f32>,
    op64: &dyn BellmanOperator,
    salt: u64,
    what: &str,
) -> f64 {
    let n = op64.n_states();
    let slack = 1e-12;
    // Values in [0, 1], exactly representable in f32, some at 0 and 1.
    let w32: Vec<f32> = (0..n)
        .map(|i| match i % 7 {
            0 => 0.0,
            1 => 1.0,
            _ => pseudo(i, salt) as f32,
        })
        .collect();
    let w64: Vec<f64> = w32.iter().map(|&x| f64::from(x)).collect();
    let per_state: Vec<f64> = (0..n).map(|i| 0.05 * pseudo(i, salt ^ 5)).collect();
    let per_input: Vec<f64> = (0..op64.n_inputs()).map(|u| 0.013 * u as f64).collect();
    let table = TableCellDelta::new(per_state, per_input).unwrap();
    let constant = gmdp_core::ConstCellDelta(0.0123456789);
    let mut gap: f64 = 0.0;
    for (dname, delta) in [("per-cell δ", &table as &dyn CellDelta), ("const δ", &constant)] {
        for (upper, w_out) in [(false, 0.0), (true, 1.0)] {
            let mut v32 = vec![0.0f32; n];
            let mut v64 = vec![0.0f64; n];
            op32.backup(&mut w32.clone(), w_out as f32, delta, Par::Seq, &mut v32, None);
            op64.backup(&mut w64.clone(), w_out, delta, Par::Seq, &mut v64, None);
            let mut inplace = w32.clone();
            op32.backup_in_place(&mut inplace, w_out as f32, delta, Par::Rayon, None);
            assert_eq!(inplace, v32, "{what}: f32 in place (parallel) equals backup bitwise");
            for s in 0..n {
                assert!(!v32[s].is_nan(), "{what}, {dname}: NaN at cell {s}");
                let (a, b) = (clip(f64::from(v32[s])), clip(v64[s]));
                if upper {
                    assert!(
                        a >= b - slack,
                        "{what}, {dname}, upper bound, cell {s}: f32 {a} below f64 {b} (gap {:e})",
                        b - a
                    );
                } else {
                    assert!(
                        a <= b + slack,
                        "{what}, {dname}, lower bound, cell {s}: f32 {a} above f64 {b} (gap {:e})",
                        a - b
                    );
                }
                gap = gap.max((a - b).abs());
            }
        }
    }
    gap
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, .. ProptestConfig::default() })]

    /// docs/soundness.md §8, "Single precision": every f32 backup of both operators is at
    /// most (lower bound) or at least (upper bound) the f64 backup of the same values, i.e.
    /// the exact-arithmetic backup of the f64 kernels up to the f64 route's own 10⁻¹²; the
    /// gap is reported in the assertion messages and bounded here by 10⁻⁴ (f32 stays useful).
    #[test]
    fn f32_backups_never_exceed_the_exact_f64_backup(model in arb_model(), salt in 0u64..1000) {
        let cfg = OperatorConfig { memory_limit: MemoryLimit::UNLIMITED, block_width: 1 + (salt as usize % 5) };
        let e64 = ExactOperator::new(model.clone(), &cfg).unwrap();
        let e32 = ExactOperator::<f32>::new_in(model.clone(), &cfg).unwrap();
        let gap = compare_f32(&e32, &e64, salt, "exact");
        prop_assert!(gap <= 1e-4, "exact: f32 gap {gap:e}");
        for tol in [0.0, 1e-6] {
            let c64 = CompatibleOperator::new(model.clone(), tol, &cfg).unwrap();
            let c32 = CompatibleOperator::<f32>::new_in(model.clone(), tol, &cfg).unwrap();
            let gap = compare_f32(&c32, &c64, salt, "compatible");
            prop_assert!(gap <= 1e-4, "compatible: f32 gap {gap:e}");
        }
    }
}

/// The same comparison on grids large enough for every blocked path of the contractions
/// (column chunks, row chunks, several column blocks, parallel tasks), naming the routes:
/// the f32 GEMM is the AVX2+FMA register kernel where the CPU has it and the switches allow
/// it, faer otherwise (`SURROGATE_NO_AVX2=1`, as CI's second pass runs; the bound holds for
/// any summation order); the f32 folds have an AVX2 route (bitwise equal to the portable
/// one), the gathers are portable code on every CPU.
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
#[test]
fn f32_backups_stay_below_f64_on_larger_grids() {
    use crate::contract::Elem;
    use gmdp_core::simd;
    let (ran, skipped) = simd::route_report();
    let gemm32 = <f32 as Elem>::register_kernel()
        .map_or("faer (no f32 register kernel in use)".to_string(), |l| {
            format!("{l:?} register kernel")
        });
    eprintln!(
        "f32 backups: GEMM {gemm32}, folds on route {:?} (AVX2 or portable), gathers portable; f64 on route {:?}; CPU routes {ran:?}, skipped (CPU lacks them) {skipped:?}",
        simd::level(),
        simd::level()
    );
    let grid = Grid::new(
        AxisBox::new(vec![-1.0, 0.0, -2.0], vec![1.0, 3.0, 2.0]).unwrap(),
        vec![37, 21, 45],
    )
    .unwrap();
    let inputs = InputGrid::from_points(1, vec![vec![-0.5], vec![0.0], vec![0.7]]).unwrap();
    let axes = vec![
        AxisDynamics {
            self_coeff: 0.9,
            parent: None,
            input_coeffs: vec![0.4],
            offset: 0.05,
            std_dev: 0.08,
        },
        AxisDynamics {
            self_coeff: 0.95,
            parent: Some((0, 0.3)),
            input_coeffs: vec![0.2],
            offset: 0.0,
            std_dev: 0.15,
        },
        AxisDynamics {
            self_coeff: 0.8,
            parent: None,
            input_coeffs: vec![0.0],
            offset: 0.1,
            std_dev: 0.2,
        },
    ];
    let model = FactoredModel::new(grid, inputs, axes).unwrap();
    let cfg = OperatorConfig::with_limit(MemoryLimit::UNLIMITED);
    let e64 = ExactOperator::new(model.clone(), &cfg).unwrap();
    let e32 = ExactOperator::<f32>::new_in(model.clone(), &cfg).unwrap();
    let gap = compare_f32(&e32, &e64, 42, "exact, 37 × 21 × 45");
    let c64 = CompatibleOperator::new(model.clone(), 1e-6, &cfg).unwrap();
    let c32 = CompatibleOperator::<f32>::new_in(model, 1e-6, &cfg).unwrap();
    let gap_c = compare_f32(&c32, &c64, 43, "compatible, 37 × 21 × 45");
    eprintln!("largest |f64 − f32| after the clip: exact {gap:e}, compatible {gap_c:e}");
    assert!(gap <= 1e-4 && gap_c <= 1e-4, "gaps {gap:e} {gap_c:e}");
}

/// The f32 fold's AVX2 route (the one f32 vector route of the folds; also taken on AVX-512
/// CPUs) gives the bits of its portable twin on every length remainder, with NaN, ±0, ties,
/// per-cell and constant δ; the routes run and skipped are reported.
// The routes run and skipped are part of the report.
#[allow(clippy::print_stderr)]
#[test]
fn f32_fold_routes_equal_the_portable_twin_bitwise() {
    use super::kernels::{Delta, Lane, fold_portable, gather_fold_portable, gather_portable};
    use gmdp_core::simd::SimdLevel;
    let to32 = |v: Vec<f64>| -> Vec<f32> { v.into_iter().map(|x| x as f32).collect() };
    let (mut ran, mut skipped) = (Vec::new(), Vec::new());
    let mut compared = 0;
    for n in 0..37usize {
        let seed = 1000 + n as u64 * 7;
        let e = to32(route_values(n, seed));
        let d = to32(route_values(n, seed + 1));
        let best0 = to32(route_values(n, seed + 2));
        // The AVX-512 level takes the same AVX2 code for f32: only the AVX2 level is asked.
        for level in [SimdLevel::Avx2Fma] {
            for (delta, w_out) in [
                (Delta::PerCell(&d[..]), 0.0f32),
                (Delta::PerCell(&d[..]), 1.0),
                (Delta::Const(0.25f32), 0.0),
                (Delta::Const(-0.0f32), 1.0),
            ] {
                let (mut b1, mut a1) = (best0.clone(), vec![3u16; n]);
                let (mut b2, mut a2) = (best0.clone(), vec![3u16; n]);
                fold_portable(&e, w_out, delta, 7, &mut b1, &mut a1);
                if !f32::fold_on(level, &e, w_out, delta, 7, &mut b2, &mut a2) {
                    if !skipped.contains(&level) {
                        skipped.push(level);
                    }
                    continue;
                }
                if !ran.contains(&level) {
                    ran.push(level);
                }
                let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&b2), bits(&b1), "{level:?} n = {n}");
                assert_eq!(a2, a1, "{level:?} n = {n}");
                compared += 1;
            }
        }
    }
    // The f32 gathers (the compatible operator's) on the same route.
    let mut gathers = 0;
    for n in 0..37usize {
        let seed = 2000 + n as u64 * 5;
        let g = to32(route_values(2 * n + 1, seed));
        let best0 = to32(route_values(n, seed + 1));
        let idx: Vec<u32> = (0..n).map(|i| ((i * 7919 + n) % (2 * n + 1)) as u32).collect();
        let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let mut want = vec![0.0f32; n];
        gather_portable(&g, &idx, &mut want);
        let mut got = vec![0.0f32; n];
        if !f32::gather_on(SimdLevel::Avx2Fma, &g, &idx, &mut got) {
            continue;
        }
        assert_eq!(bits(&got), bits(&want), "f32 gather n = {n}");
        for (w_out, dc) in [(0.0f32, 0.01f32), (1.0, 0.25), (0.5, f32::NAN)] {
            let (mut b1, mut a1) = (best0.clone(), vec![3u16; n]);
            gather_fold_portable(&g, &idx, w_out, dc, 7, &mut b1, Some(&mut a1));
            let (mut b2, mut a2) = (best0.clone(), vec![3u16; n]);
            assert!(f32::gather_fold_on(
                SimdLevel::Avx2Fma,
                &g,
                &idx,
                w_out,
                dc,
                7,
                &mut b2,
                Some(&mut a2)
            ));
            assert_eq!((bits(&b2), &a2), (bits(&b1), &a1), "f32 gather fold n = {n}");
            let mut b3 = best0.clone();
            assert!(f32::gather_fold_on(SimdLevel::Avx2Fma, &g, &idx, w_out, dc, 7, &mut b3, None));
            assert_eq!(bits(&b3), bits(&b1), "f32 gather fold, no argmax, n = {n}");
        }
        gathers += 1;
    }
    eprintln!(
        "f32 fold: {compared} cases compared bitwise, f32 gathers {gathers}; ran {ran:?}, skipped (CPU lacks them) {skipped:?}"
    );
    if gmdp_core::simd::cpu_supports(SimdLevel::Avx2Fma) {
        assert_eq!(gathers, 37, "the AVX2 f32 gathers must run on this CPU");
    }
    if gmdp_core::simd::cpu_supports(SimdLevel::Avx2Fma) {
        assert!(ran.contains(&SimdLevel::Avx2Fma), "the AVX2 f32 fold must run on this CPU");
    }
}
