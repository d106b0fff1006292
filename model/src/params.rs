//! Physical parameters of the robot (docs/model.md §1) and the constants derived from them.
//!
//! These numbers appear here once; every other module reads them from [`Constants`].

/// The robot's physical parameters, as docs/model.md §1 tabulates them (SI units).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Params {
    /// Platform body mass m_p [kg].
    pub m_p: f64,
    /// Mass of one wheel m_k [kg] (four wheels).
    pub m_k: f64,
    /// Platform body inertia about its vertical axis I_p [kg m²].
    pub i_p: f64,
    /// One wheel about its axle I_k [kg m²].
    pub i_k: f64,
    /// Wheel radius r [m].
    pub r: f64,
    /// Half of the track width c [m].
    pub c: f64,
    /// Centre of mass to the front axle a [m].
    pub a_front: f64,
    /// Centre of mass to the rear axle b [m].
    pub b_rear: f64,
    /// Arm link 1 (vertical column) length [m].
    pub l1: f64,
    /// Arm link 1 mass [kg].
    pub m1: f64,
    /// Arm link 2 (uniform slender rod) length [m].
    pub l2: f64,
    /// Arm link 2 mass [kg].
    pub m2: f64,
    /// Link 1 about its vertical axis J1 [kg m²].
    pub j1: f64,
    /// Gravity [m/s²].
    pub g: f64,
    /// Width of the smooth sign in the terrain forces ε_s [m/s] (docs/model.md §5).
    pub eps_s: f64,
}

impl Params {
    /// The values of docs/model.md §1 and §5.
    pub const PAPER: Params = Params {
        m_p: 60.0,
        m_k: 3.0,
        i_p: 10.0,
        i_k: 0.034,
        r: 0.15,
        c: 0.75,
        a_front: 0.6,
        b_rear: 0.6,
        l1: 0.5,
        m1: 20.0,
        l2: 1.0,
        m2: 15.0,
        j1: 0.1,
        g: 9.81,
        eps_s: 0.01,
    };
}

impl Default for Params {
    fn default() -> Self {
        Self::PAPER
    }
}

/// The constants the dynamics use, derived once from [`Params`] (docs/model.md §1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Constants {
    /// Everything that translates rigidly with (x, y): m_p + 4 m_k + m1 [kg].
    pub m_b: f64,
    /// Platform and wheels about the vertical axis [kg m²].
    pub i_b: f64,
    /// One wheel about its axle [kg m²].
    pub i_k: f64,
    /// Link 1 about its vertical axis [kg m²].
    pub j1: f64,
    /// Link 2 mass [kg].
    pub m2: f64,
    /// Joint 2 to the centre of mass of link 2, l2 / 2 [m].
    pub ell: f64,
    /// Link 2 about an axis perpendicular to it through its centre, m2 l2² / 12 [kg m²].
    pub i_r: f64,
    /// Half track width [m].
    pub c: f64,
    /// Wheel radius [m].
    pub r: f64,
    /// Centre of mass to the front axle [m].
    pub a_front: f64,
    /// Centre of mass to the rear axle [m].
    pub b_rear: f64,
    /// Gravity [m/s²].
    pub g: f64,
    /// Total mass m_p + 4 m_k + m1 + m2 [kg].
    pub m_tot: f64,
    /// Normal load on each wheel, m_tot g / 4 [N] (load transfer neglected).
    pub normal_load: f64,
    /// Smooth-sign width [m/s].
    pub eps_s: f64,
}

impl From<&Params> for Constants {
    fn from(p: &Params) -> Self {
        let m_tot = p.m_p + 4.0 * p.m_k + p.m1 + p.m2;
        Constants {
            m_b: p.m_p + 4.0 * p.m_k + p.m1,
            i_b: p.i_p
                + 2.0 * p.m_k * (p.a_front * p.a_front + p.c * p.c)
                + 2.0 * p.m_k * (p.b_rear * p.b_rear + p.c * p.c),
            i_k: p.i_k,
            j1: p.j1,
            m2: p.m2,
            ell: p.l2 / 2.0,
            i_r: p.m2 * p.l2 * p.l2 / 12.0,
            c: p.c,
            r: p.r,
            a_front: p.a_front,
            b_rear: p.b_rear,
            g: p.g,
            m_tot,
            normal_load: m_tot * p.g / 4.0,
            eps_s: p.eps_s,
        }
    }
}

impl Default for Constants {
    fn default() -> Self {
        Constants::from(&Params::PAPER)
    }
}
