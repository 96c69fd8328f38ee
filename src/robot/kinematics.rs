//! Forward kinematics, the positional Jacobian, and damped-least-squares IK that respects
//! joint limits and warm-starts from the last solution.

use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3,
};

use super::model::{JointKind, RobotError, RobotModel};

/// Every joint's frame in the base frame (after its motion), then the tip.
pub fn frames(
    model: &RobotModel,
    q: &[f64],
) -> Result<(Vec<Isometry3<f64>>, Isometry3<f64>), RobotError> {
    if q.len() != model.dof() {
        return Err(RobotError::Dimension {
            expected: model.dof(),
            got: q.len(),
        });
    }
    let mut t = Isometry3::identity();
    let mut out = Vec::with_capacity(q.len());
    for (joint, &v) in model.joints.iter().zip(q) {
        t *= joint.origin;
        t *= match joint.kind {
            JointKind::Revolute => Isometry3::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_axis_angle(&joint.axis, v),
            ),
            JointKind::Prismatic => Isometry3::from_parts(
                Translation3::from(joint.axis.into_inner() * v),
                UnitQuaternion::identity(),
            ),
        };
        out.push(t);
    }
    Ok((out, t * model.tip))
}

/// The tip's pose for joint values `q`.
pub fn forward(model: &RobotModel, q: &[f64]) -> Result<Isometry3<f64>, RobotError> {
    frames(model, q).map(|(_, tip)| tip)
}

/// The 3×n Jacobian of the tip position with respect to the joints.
pub fn position_jacobian(model: &RobotModel, q: &[f64]) -> Result<DMatrix<f64>, RobotError> {
    let (joint_frames, tip) = frames(model, q)?;
    let p = tip.translation.vector;
    let mut j = DMatrix::zeros(3, q.len());
    for (i, (frame, joint)) in joint_frames.iter().zip(&model.joints).enumerate() {
        let axis = frame.rotation * joint.axis.into_inner();
        let column = match joint.kind {
            JointKind::Revolute => axis.cross(&(p - frame.translation.vector)),
            JointKind::Prismatic => axis,
        };
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&column);
    }
    Ok(j)
}

/// Options of the damped-least-squares solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IkOptions {
    /// Damping λ: larger is steadier near singularities, slower elsewhere.
    pub damping: f64,
    pub max_iterations: usize,
    /// Stop when the tip is this close to the target (m).
    pub tolerance: f64,
    /// Largest joint step per iteration (rad or m), for stability.
    pub max_step: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            damping: 0.05,
            max_iterations: 200,
            tolerance: 1e-4,
            max_step: 0.2,
        }
    }
}

/// A solution, whether or not it reached the target.
#[derive(Clone, Debug, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    /// Distance from the tip to the target (m).
    pub residual: f64,
    /// Whether the residual is within tolerance; otherwise `q` is the closest pose found.
    pub reached: bool,
    pub iterations: usize,
}

/// Solves for joint values putting the tip at `target` (base frame), starting from `seed`
/// (the last solution, for continuity) and keeping every joint within its limits.
///
/// Each step is Δq = Jᵀ(JJᵀ + λ²I)⁻¹e, clamped to `max_step` and to the limits. A target
/// out of reach converges to the closest reachable pose and reports `reached: false`.
pub fn solve_position(
    model: &RobotModel,
    target: &Point3<f64>,
    seed: &[f64],
    options: &IkOptions,
) -> Result<IkSolution, RobotError> {
    let clamp = |q: &mut [f64]| {
        for (v, j) in q.iter_mut().zip(&model.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    };
    let mut q = seed.to_vec();
    if q.len() != model.dof() {
        return Err(RobotError::Dimension {
            expected: model.dof(),
            got: q.len(),
        });
    }
    clamp(&mut q);
    let lambda2 = options.damping * options.damping;
    let mut residual = f64::INFINITY;
    for iteration in 0..=options.max_iterations {
        let tip = forward(model, &q)?.translation.vector;
        let error: Vector3<f64> = target.coords - tip;
        residual = error.norm();
        if residual <= options.tolerance || iteration == options.max_iterations {
            return Ok(IkSolution {
                q,
                residual,
                reached: residual <= options.tolerance,
                iterations: iteration,
            });
        }
        let j = position_jacobian(model, &q)?;
        let jjt: Matrix3<f64> = (&j * j.transpose()).fixed_view::<3, 3>(0, 0).into_owned()
            + Matrix3::identity() * lambda2;
        let Some(inv) = jjt.try_inverse() else { break };
        let dq: DVector<f64> = j.transpose() * DVector::from_column_slice((inv * error).as_slice());
        let scale = (options.max_step / dq.amax().max(1e-12)).min(1.0);
        for (v, d) in q.iter_mut().zip(dq.iter()) {
            *v += d * scale;
        }
        clamp(&mut q);
    }
    Ok(IkSolution {
        q,
        residual,
        reached: false,
        iterations: options.max_iterations,
    })
}

/// The 6×n geometric Jacobian of the tip: rows 0–2 the linear velocity (m/rad), rows 3–5
/// the angular velocity (rad/rad), both in the base frame.
pub fn jacobian(model: &RobotModel, q: &[f64]) -> Result<DMatrix<f64>, RobotError> {
    let (joint_frames, tip) = frames(model, q)?;
    let p = tip.translation.vector;
    let mut j = DMatrix::zeros(6, q.len());
    for (i, (frame, joint)) in joint_frames.iter().zip(&model.joints).enumerate() {
        let axis = frame.rotation * joint.axis.into_inner();
        let (linear, angular) = match joint.kind {
            JointKind::Revolute => (axis.cross(&(p - frame.translation.vector)), axis),
            JointKind::Prismatic => (axis, Vector3::zeros()),
        };
        j.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
        j.fixed_view_mut::<3, 1>(3, i).copy_from(&angular);
    }
    Ok(j)
}

/// A matrix's condition number (largest over smallest singular value; ∞ when singular).
///
/// ```
/// use posebridge::robot::kinematics::condition_number;
/// let m = nalgebra::DMatrix::from_row_slice(2, 2, &[2.0, 0.0, 0.0, 0.5]);
/// assert!((condition_number(&m) - 4.0).abs() < 1e-12);
/// assert!(condition_number(&nalgebra::DMatrix::zeros(2, 2)).is_infinite());
/// ```
pub fn condition_number(m: &DMatrix<f64>) -> f64 {
    let sv = m.clone().singular_values();
    let (hi, lo) = (sv.max(), sv.min());
    if lo > 0.0 && hi.is_finite() {
        hi / lo
    } else {
        f64::INFINITY
    }
}

/// How much of the tool's orientation a pose target asks for.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Orientation {
    /// All three rotations (arms with six or more joints).
    Full,
    /// Only where this tool axis (in the tip frame) points: two rotations.
    Axis(Vector3<f64>),
    /// Position only (what is left free goes to the posture).
    Free,
}

/// The orientation error (a rotation vector, base frame) and its Jacobian rows.
fn orientation_task(
    orientation: Orientation,
    target: &UnitQuaternion<f64>,
    tip: &UnitQuaternion<f64>,
    jo: DMatrix<f64>,
) -> (Vector3<f64>, DMatrix<f64>) {
    match orientation {
        Orientation::Full => ((target * tip.inverse()).scaled_axis(), jo),
        Orientation::Axis(axis) => {
            let (now, want) = (tip * axis, target * axis);
            let e = now.cross(&want);
            // Only turning about an axis across `now` moves it: project the rows.
            let across = Matrix3::identity() - now * now.transpose();
            let p = DMatrix::from_column_slice(3, 3, across.as_slice());
            (e, p * jo)
        }
        Orientation::Free => (Vector3::zeros(), DMatrix::zeros(3, jo.ncols())),
    }
}

/// The Jacobian of the task [`solve_pose`] solves (position rows, then orientation rows
/// scaled by `reach` in metres so that both weigh alike on any size of arm), for the
/// condition number near singularities.
pub fn task_jacobian(
    model: &RobotModel,
    q: &[f64],
    orientation: Orientation,
    reach: f64,
) -> Result<DMatrix<f64>, RobotError> {
    let j = jacobian(model, q)?;
    let tip = forward(model, q)?.rotation;
    let (_, jo) = orientation_task(orientation, &tip, &tip, j.rows(3, 3).into_owned());
    if orientation == Orientation::Free {
        return Ok(j.rows(0, 3).into_owned());
    }
    let mut out = j;
    out.rows_mut(3, 3).copy_from(&(jo * reach));
    Ok(out)
}

/// Options of the pose solver beyond [`IkOptions`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseOptions {
    pub ik: IkOptions,
    pub orientation: Orientation,
    /// Stop when the orientation is this close too (rad).
    pub orientation_tolerance: f64,
    /// Per iteration, the share of the way to the posture taken in what the position and
    /// orientation leave free (the null space), so closed paths come back to the same
    /// joints.
    pub posture_gain: f64,
}

impl Default for PoseOptions {
    fn default() -> Self {
        Self {
            ik: IkOptions {
                max_iterations: 60,
                ..IkOptions::default()
            },
            orientation: Orientation::Full,
            orientation_tolerance: 1e-3,
            posture_gain: 0.05,
        }
    }
}

/// The projector onto what the 6×n Jacobian leaves free: I − Σ vₖvₖᵀ over the right
/// singular vectors whose singular value is within 1000× of the largest (weaker directions
/// count as free: the posture takes them, and the position and orientation hardly move).
fn null_space(j: &DMatrix<f64>, eye: &DMatrix<f64>) -> DMatrix<f64> {
    let svd = j.clone().svd(false, true);
    let mut null = eye.clone();
    if let Some(v_t) = &svd.v_t {
        let top = svd.singular_values.max();
        for (k, &sigma) in svd.singular_values.iter().enumerate() {
            if sigma * 1000.0 > top {
                let v = v_t.row(k).transpose();
                null -= &v * v.transpose();
            }
        }
    }
    null
}

/// The damped pseudo-inverse Jᵀ(JJᵀ + λ²I)⁻¹ (`None` if that is not invertible).
fn damped_pinv(j: &DMatrix<f64>, lambda2: f64) -> Option<DMatrix<f64>> {
    let r = j.nrows();
    let jjt = j * j.transpose() + DMatrix::identity(r, r) * lambda2;
    jjt.try_inverse().map(|inv| j.transpose() * inv)
}

/// Solves for joint values putting the tip at `target`'s position and, as far as the
/// position leaves freedom, its orientation; what both leave free moves towards
/// `posture`. Warm-starts from `seed`, keeps every joint within its limits. `reached`
/// refers to the position (a 5-joint arm cannot take every orientation).
///
/// Each iteration is task-priority DLS: Δq = J_p⁺e_p + (J_o N_p)⁺(e_o − J_o J_p⁺e_p) + N·k(q* − q),
/// with N_p = I − J_p⁺J_p and N the null space of both tasks.
pub fn solve_pose(
    model: &RobotModel,
    target: &Isometry3<f64>,
    seed: &[f64],
    posture: &[f64],
    options: &PoseOptions,
) -> Result<IkSolution, RobotError> {
    let n = model.dof();
    if seed.len() != n || posture.len() != n {
        return Err(RobotError::Dimension {
            expected: n,
            got: if seed.len() != n {
                seed.len()
            } else {
                posture.len()
            },
        });
    }
    let clamp = |q: &mut [f64]| {
        for (v, j) in q.iter_mut().zip(&model.joints) {
            *v = v.clamp(j.lower, j.upper);
        }
    };
    let mut q = seed.to_vec();
    clamp(&mut q);
    let o = &options.ik;
    let lambda2 = o.damping * o.damping;
    let eye = DMatrix::<f64>::identity(n, n);
    let mut residual = f64::INFINITY;
    for iteration in 0..=o.max_iterations {
        let tip = forward(model, &q)?;
        let e_p: Vector3<f64> = target.translation.vector - tip.translation.vector;
        let j = jacobian(model, &q)?;
        let (e_o, jo) = orientation_task(
            options.orientation,
            &target.rotation,
            &tip.rotation,
            j.rows(3, 3).into_owned(),
        );
        residual = e_p.norm();
        let done = residual <= o.tolerance && e_o.norm() <= options.orientation_tolerance;
        if done || iteration == o.max_iterations {
            return Ok(IkSolution {
                q,
                residual,
                reached: residual <= o.tolerance,
                iterations: iteration,
            });
        }
        let jp = j.rows(0, 3).into_owned();
        let Some(jp_pinv) = damped_pinv(&jp, lambda2) else {
            break;
        };
        let n_p = &eye - &jp_pinv * &jp;
        let dq1 = &jp_pinv * DVector::from_column_slice(e_p.as_slice());
        let jo_n = &jo * &n_p;
        let Some(jo_pinv) = damped_pinv(&jo_n, lambda2) else {
            break;
        };
        let e_o2 = DVector::from_column_slice(e_o.as_slice()) - &jo * &dq1;
        let dq2 = &jo_pinv * e_o2;
        let mut task = j.clone();
        task.rows_mut(3, 3).copy_from(&jo);
        let null = null_space(&task, &eye);
        let to_posture = DVector::from_iterator(n, posture.iter().zip(&q).map(|(p, v)| p - v));
        let dq3 = null * to_posture * options.posture_gain;
        let dq = dq1 + dq2 + dq3;
        let scale = (o.max_step / dq.amax().max(1e-12)).min(1.0);
        for (v, d) in q.iter_mut().zip(dq.iter()) {
            *v += d * scale;
        }
        clamp(&mut q);
    }
    Ok(IkSolution {
        q,
        residual,
        reached: false,
        iterations: o.max_iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn ur5e() -> RobotModel {
        RobotModel::from_urdf(include_str!("../../robots/ur5e.urdf")).unwrap()
    }

    /// The UR5e's standard DH chain, computed independently of the URDF.
    fn dh_forward(q: &[f64]) -> Vector3<f64> {
        let d = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
        let a = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
        let alpha = [FRAC_PI_2, 0.0, 0.0, FRAC_PI_2, -FRAC_PI_2, 0.0];
        let mut t = nalgebra::Matrix4::identity();
        for i in 0..6 {
            let (st, ct) = q[i].sin_cos();
            let (sa, ca) = alpha[i].sin_cos();
            #[rustfmt::skip]
            let a_i = nalgebra::Matrix4::new(
                ct, -st * ca, st * sa, a[i] * ct,
                st, ct * ca, -ct * sa, a[i] * st,
                0.0, sa, ca, d[i],
                0.0, 0.0, 0.0, 1.0,
            );
            t *= a_i;
        }
        Vector3::new(t[(0, 3)], t[(1, 3)], t[(2, 3)])
    }

    fn pseudo_random(n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                (0..6)
                    .map(|_| {
                        s = s
                            .wrapping_mul(6364136223846793005)
                            .wrapping_add(1442695040888963407);
                        ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5)
                            * 2.0
                            * std::f64::consts::PI
                            * 0.8
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn urdf_forward_kinematics_matches_the_dh_parameters() {
        let m = ur5e();
        for q in pseudo_random(50, 7) {
            let tip = forward(&m, &q).unwrap().translation.vector;
            assert!((tip - dh_forward(&q)).norm() < 1e-9, "{q:?}");
        }
        // All zeros: the arm stretched along −x, tool down the wrist offsets.
        let tip = forward(&m, &[0.0; 6]).unwrap().translation.vector;
        assert!(
            (tip - Vector3::new(-0.8172, -0.2329, 0.0628)).norm() < 1e-4,
            "{tip:?}"
        );
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let m = ur5e();
        let q = pseudo_random(1, 3).remove(0);
        let j = position_jacobian(&m, &q).unwrap();
        for i in 0..6 {
            let (mut lo, mut hi) = (q.clone(), q.clone());
            lo[i] -= 1e-6;
            hi[i] += 1e-6;
            let d = (forward(&m, &hi).unwrap().translation.vector
                - forward(&m, &lo).unwrap().translation.vector)
                / 2e-6;
            assert!((d - j.column(i)).norm() < 1e-6, "column {i}");
        }
    }

    #[test]
    fn reachable_targets_are_reached_within_5_mm_and_limits_hold() {
        let m = ur5e();
        let mut reached = 0;
        let targets = pseudo_random(40, 11);
        for q_true in &targets {
            let target = Point3::from(forward(&m, q_true).unwrap().translation.vector);
            // Warm start from a nearby pose, as a stream would.
            let seed: Vec<f64> = q_true.iter().map(|v| v + 0.3).collect();
            let sol = solve_position(&m, &target, &seed, &IkOptions::default()).unwrap();
            let tip = forward(&m, &sol.q).unwrap().translation.vector;
            for (v, j) in sol.q.iter().zip(&m.joints) {
                assert!(*v >= j.lower && *v <= j.upper);
            }
            if sol.reached {
                reached += 1;
                assert!((tip - target.coords).norm() < 0.005);
            }
        }
        assert!(reached >= 38, "{reached}/40 warm-started targets reached");
    }

    #[test]
    fn an_unreachable_target_gets_the_closest_pose_and_is_flagged() {
        let m = ur5e();
        let target = Point3::new(3.0, 0.0, 0.5);
        let sol = solve_position(&m, &target, &[0.1; 6], &IkOptions::default()).unwrap();
        assert!(!sol.reached);
        let tip = forward(&m, &sol.q).unwrap().translation.vector;
        // Stretched toward the target: the residual is about the distance beyond the reach.
        let reach_gap = target.coords.norm() - tip.norm();
        assert!((sol.residual - (target.coords - tip).norm()).abs() < 1e-9);
        assert!(
            reach_gap > 1.9 && sol.residual < 2.3,
            "gap {reach_gap}, residual {}",
            sol.residual
        );
        assert!(solve_position(&m, &target, &[0.0; 5], &IkOptions::default()).is_err());
    }

    #[test]
    fn the_full_jacobian_matches_finite_differences_in_position_and_orientation() {
        let m = ur5e();
        let q = pseudo_random(1, 5).remove(0);
        let j = jacobian(&m, &q).unwrap();
        for i in 0..6 {
            let (mut lo, mut hi) = (q.clone(), q.clone());
            lo[i] -= 1e-6;
            hi[i] += 1e-6;
            let (a, b) = (forward(&m, &lo).unwrap(), forward(&m, &hi).unwrap());
            let d = (b.translation.vector - a.translation.vector) / 2e-6;
            let w = (b.rotation * a.rotation.inverse()).scaled_axis() / 2e-6;
            assert!((d - j.fixed_view::<3, 1>(0, i)).norm() < 1e-6, "linear {i}");
            assert!(
                (w - j.fixed_view::<3, 1>(3, i)).norm() < 1e-6,
                "angular {i}"
            );
        }
    }

    #[test]
    fn poses_are_reached_in_position_and_orientation() {
        let m = ur5e();
        let mut reached = 0;
        for q_true in pseudo_random(30, 21) {
            let target = forward(&m, &q_true).unwrap();
            let seed: Vec<f64> = q_true.iter().map(|v| v + 0.1).collect();
            let o = PoseOptions::default();
            let sol = solve_pose(&m, &target, &seed, &seed, &o).unwrap();
            let got = forward(&m, &sol.q).unwrap();
            let angle = (got.rotation * target.rotation.inverse()).angle();
            if sol.reached && angle < 2e-3 {
                reached += 1;
            }
        }
        assert!(reached >= 27, "{reached}/30 warm-started poses reached");
    }
}
