//! docs/soundness.md §8, "Single precision": the f32 value iteration (operators and
//! synthesis) against the f64 one on random small linear systems.

use abstraction::{Grid, GriddingMode, InputGrid, LabelFaces, LabelNorm, MemoryLimit};
use gmdp_core::AxisBox;
use gmdp_core::{ConstCellDelta, DfaStateId, Par, Precision, StateId};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use synth::{NoObserver, Stopping, SynthConfig};

use super::{AbstractionConfig, LabelConfig, LinearSystem, build_abstraction, synthesize};

/// A 2-D system `x⁺ = A x + B u + c + w` with lower-triangular `A` (the tensor operators'
/// structure), two inputs, a safe box and a target box.
fn system(a: [f64; 3], b: [f64; 2], c: [f64; 2], sd: [f64; 2], target: [f64; 2]) -> LinearSystem {
    let a = DMatrix::from_row_slice(2, 2, &[a[0], 0.0, a[1], a[2]]);
    LinearSystem {
        name: "random".into(),
        a,
        b: DMatrix::from_row_slice(2, 1, &b),
        offset: DVector::from_row_slice(&c),
        noise_factor: DMatrix::from_diagonal(&DVector::from_row_slice(&sd)),
        grid_std_devs: sd.to_vec(),
        output: DMatrix::identity(2, 2),
        output_axes: vec![0, 1],
        inputs: InputGrid::from_points(1, vec![vec![-0.6], vec![0.5]]).unwrap(),
        regions: vec![
            ("safe".into(), AxisBox::new(vec![-1.8, -1.8], vec![1.8, 1.8]).unwrap()),
            (
                "target".into(),
                AxisBox::new(vec![target[0], target[1]], vec![target[0] + 0.8, target[1] + 0.8])
                    .unwrap(),
            ),
        ],
        domain: None,
    }
}

fn config(kernel: GriddingMode, precision: Precision) -> AbstractionConfig {
    AbstractionConfig {
        kernel,
        truncation: 0.0,
        labels: LabelConfig {
            epsilon: 0.05,
            norm: LabelNorm::Inf,
            faces: LabelFaces::All,
            reach: None,
        },
        limit: MemoryLimit::UNLIMITED,
        synthesis: Some((1, true)),
        precision,
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, .. ProptestConfig::default() })]

    /// On every cell, after any number of sweeps: f32 lower ≤ f64 lower + 10⁻⁹ and f32
    /// upper ≥ f64 upper − 10⁻⁹ (10⁻⁹: far above the f64 route's own rounding, far below
    /// f32's), no NaN, and the largest gap reported.
    #[test]
    fn f32_values_stay_below_f64(
        a in (0.5f64..1.0, -0.4f64..0.4, 0.5f64..1.0),
        b in (-0.5f64..0.5, -0.5f64..0.5),
        c in (-0.2f64..0.2, -0.2f64..0.2),
        sd in (0.05f64..0.5, 0.05f64..0.5),
        target in (-1.5f64..0.7, -1.5f64..0.7),
        counts in (3usize..20, 3usize..20),
        sweeps in 1usize..30,
        delta in 0.0f64..0.05,
        compatible in any::<bool>(),
    ) {
        let sys = system([a.0, a.1, a.2], [b.0, b.1], [c.0, c.1], [sd.0, sd.1], [target.0, target.1]);
        let grid = Grid::new(AxisBox::new(vec![-2.0, -2.0], vec![2.0, 2.0]).unwrap(), vec![counts.0, counts.1]).unwrap();
        let kernel = if compatible { GriddingMode::COMPATIBLE_DEFAULT } else { GriddingMode::Exact };
        let props: Vec<String> = vec!["safe".into(), "target".into()];
        let dfa = synth::Dfa::from_formula_text("safe U target", &props).unwrap();
        let synth_config = SynthConfig { stopping: Stopping::Sweeps(sweeps), upper_bound: true, par: Par::Rayon };
        let d = ConstCellDelta(delta);
        let mut results = Vec::new();
        for precision in [Precision::F64, Precision::F32] {
            let abs = build_abstraction(&sys, grid.clone(), &config(kernel, precision)).unwrap();
            prop_assert_eq!(abs.operator.precision(), precision);
            let r = synthesize(&abs.operator, &abs.labels, &dfa, &d, &synth_config, &mut NoObserver, None).unwrap();
            prop_assert_eq!(r.lower.precision(), precision);
            results.push(r);
        }
        let (r64, r32) = (&results[0], &results[1]);
        let n = grid.n_cells();
        let (mut gap_lower, mut gap_upper) = (0.0f64, 0.0f64);
        for q in 0..dfa.n_states() {
            let q = DfaStateId::new(q);
            for s in 0..n {
                let s = StateId::new(s);
                let (l64, l32) = (r64.lower.get(q, s), r32.lower.get(q, s));
                let (u64_, u32_) = (r64.upper.as_ref().unwrap().get(q, s), r32.upper.as_ref().unwrap().get(q, s));
                prop_assert!(!l32.is_nan() && !u32_.is_nan(), "NaN at {:?} {:?}", q, s);
                prop_assert!(l32 <= l64 + 1e-9, "lower: f32 {} above f64 {} by {:e} ({:?}, {:?})", l32, l64, l32 - l64, q, s);
                prop_assert!(u32_ >= u64_ - 1e-9, "upper: f32 {} below f64 {} by {:e} ({:?}, {:?})", u32_, u64_, u64_ - u32_, q, s);
                prop_assert!((0.0..=1.0).contains(&l32) && (0.0..=1.0).contains(&u32_));
                gap_lower = gap_lower.max(l64 - l32);
                gap_upper = gap_upper.max(u32_ - u64_);
            }
        }
        // f32 is useful: its bounds stay within 10⁻³ of f64's on these grids.
        prop_assert!(gap_lower <= 1e-3 && gap_upper <= 1e-3, "gaps: lower {:e}, upper {:e}", gap_lower, gap_upper);
    }
}
