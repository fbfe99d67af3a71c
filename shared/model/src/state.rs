//! The state vector x (96 values) and the action vector u (24 values).
//!
//! Layout of x, all in SI units, expressed in the world frame (z up):
//! - `x[0..36]`: the 12 node positions relative to the centre of mass (m), node-major
//!   (node i occupies `x[3i..3i+3]`);
//! - `x[36..72]`: the 12 node velocities (m/s), same order;
//! - `x[72..96]`: the 24 motor rest lengths l0 (m), in cable order.
//!
//! The action u holds the 24 motor targets as rest lengths (m), in cable order.

/// Number of nodes (rod end points).
pub const NODES: usize = 12;
/// Number of rods.
pub const RODS: usize = 6;
/// Number of cables (each has one motor).
pub const CABLES: usize = 24;
/// Dimension of the state x.
pub const STATE_DIM: usize = 96;
/// Dimension of the action u (motor target rest lengths, m).
pub const ACTION_DIM: usize = 24;
/// Offset of node positions in x.
pub const POS_OFFSET: usize = 0;
/// Offset of node velocities in x.
pub const VEL_OFFSET: usize = 36;
/// Offset of motor rest lengths in x.
pub const REST_OFFSET: usize = 72;

/// The 12 node positions (m, relative to the centre of mass, world frame) of a state vector.
pub fn node_positions(x: &[f64]) -> [[f64; 3]; NODES] {
    std::array::from_fn(|i| std::array::from_fn(|k| x[POS_OFFSET + 3 * i + k]))
}
