//! The lifted matrix G of eq. (14): structure, ordering, and agreement of its two forms.

use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use rehab_ilc::model::{FirstOrderChannel, LiftedSystem, StateSpace};

#[test]
fn paper_g_has_the_documented_entries() {
    let sys = LiftedSystem::paper(71, 0.1).unwrap();
    let g = sys.dense();
    assert_eq!(g.shape(), (142, 142));
    // first block row zero (relative degree one)
    assert!(g.rows(0, 2).iter().all(|&v| v == 0.0));
    // M(k) from alpha(i): b a^(k-1-i), a = exp(-0.1/0.1), b = -11.45 (1 - a)
    let a = (-1.0f64).exp();
    let b = -11.45 * (1.0 - a);
    assert!((g[(2, 0)] - b).abs() < 1e-12);
    assert!((g[(2 * 5, 2 * 2)] - b * a.powi(2)).abs() < 1e-12);
    // Theta(k) from y(i): tau = 0.01 s, so one sample later almost the full gain -600
    let at = (-10.0f64).exp();
    assert!((g[(2 * 3 + 1, 2 * 2 + 1)] - (-600.0 * (1.0 - at))).abs() < 1e-9);
    // channels are decoupled: alpha never reaches Theta, y never reaches M
    for k in 0..71 {
        for i in 0..71 {
            assert_eq!(g[(2 * k + 1, 2 * i)], 0.0);
            assert_eq!(g[(2 * k, 2 * i + 1)], 0.0);
        }
    }
    // strictly lower block-triangular and Toeplitz
    for k in 0..71 {
        for i in k..71 {
            assert_eq!(g.view((2 * k, 2 * i), (2, 2)).norm(), 0.0);
        }
    }
    assert_eq!(g[(2 * 10, 2 * 4)], g[(2 * 20, 2 * 14)]);
    // static gain: a unit step in alpha settles at -11.45 Nm
    let step = DVector::from_fn(142, |i, _| if i % 2 == 0 { 1.0 } else { 0.0 });
    assert!(((&g * step)[140] + 11.45).abs() < 1e-3);
}

#[test]
fn first_order_channels_equal_their_state_space_form() {
    let ch = [
        FirstOrderChannel {
            gain: 2.0,
            tau: 0.3,
        },
        FirstOrderChannel {
            gain: -5.0,
            tau: 0.05,
        },
    ];
    let a = DMatrix::from_diagonal(&DVector::from_vec(vec![
        (-0.1f64 / 0.3).exp(),
        (-0.1f64 / 0.05).exp(),
    ]));
    let b = DMatrix::from_diagonal(&DVector::from_vec(vec![
        2.0 * (1.0 - (-0.1f64 / 0.3).exp()),
        -5.0 * (1.0 - (-0.1f64 / 0.05).exp()),
    ]));
    let ss = StateSpace::new(a, b, DMatrix::identity(2, 2)).unwrap();
    let g1 = LiftedSystem::from_channels(&ch, 9, 0.1).unwrap().dense();
    let g2 = LiftedSystem::new(ss, 9, 0.1).unwrap().dense();
    assert!((g1 - g2).amax() < 1e-14);
}

#[test]
fn invalid_models_are_refused() {
    assert!(LiftedSystem::paper(1, 0.1).is_err());
    assert!(LiftedSystem::paper(71, 0.0).is_err());
    assert!(LiftedSystem::from_channels(
        &[FirstOrderChannel {
            gain: 1.0,
            tau: -1.0
        }],
        5,
        0.1
    )
    .is_err());
    assert!(StateSpace::new(
        DMatrix::zeros(2, 2),
        DMatrix::zeros(3, 1),
        DMatrix::zeros(1, 2)
    )
    .is_err());
}

fn matrix(rows: usize, cols: usize, v: &[f64]) -> DMatrix<f64> {
    DMatrix::from_fn(rows, cols, |i, j| v[(i * cols + j) % v.len()])
}

proptest! {
    /// For any MIMO (A, B, C), any N: the recursion equals the dense G, and G's blocks are the
    /// Markov parameters C A^(k-1-i) B.
    #[test]
    fn recursion_equals_dense_g_for_any_mimo_model(
        n in 1usize..4, l in 1usize..3, m in 1usize..3, samples in 2usize..15,
        vals in prop::collection::vec(-0.6f64..0.6, 16),
        du in prop::collection::vec(-1.0f64..1.0, 45),
    ) {
        let ss = StateSpace::new(matrix(n, n, &vals), matrix(n, l, &vals[3..]), matrix(m, n, &vals[7..])).unwrap();
        let sys = LiftedSystem::new(ss.clone(), samples, 0.05).unwrap();
        let g = sys.dense();
        prop_assert_eq!(g.shape(), (m * samples, l * samples));
        let u = DVector::from_fn(l * samples, |i, _| du[i % du.len()]);
        prop_assert!((&g * &u - sys.apply(&u)).amax() < 1e-12);
        if samples > 3 {
            let expected = &ss.c * &ss.a * &ss.a * &ss.b;
            let block = g.view((3 * m, 0), (m, l)).clone_owned();
            prop_assert!((block - expected).amax() < 1e-12);
        }
    }
}
