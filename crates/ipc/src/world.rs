//! The world around the robot as lwr-sim sees it (`robot/world`, publish-subscribe, lwr-sim →
//! viewers): the table, the reaching target, the cups and the balance, so that a viewer
//! (`reblend view`) draws the scene without knowing the task worlds. A real robot has no
//! such service; a viewer then shows the arm alone. Every field is valid for any bit
//! pattern: [`WorldView::check`] is what a reader calls first.

use iceoryx2::prelude::*;

use crate::SCHEMA;

/// Which world lwr-sim runs (`WorldView::kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum WorldKind {
    /// No world: the arm and the table of the reaching task.
    None = 0,
    /// The moving table target (`--world reach-target`).
    ReachTarget = 1,
    /// The pouring world (`--world pour`).
    Pour = 2,
}

/// One snapshot of the world, in the robot's base frame \[m, kg, s\].
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[type_name("reblend::WorldView")]
#[repr(C)]
pub struct WorldView {
    /// Must be [`SCHEMA`].
    pub schema: u32,
    /// [`WorldKind`] code.
    pub kind: u32,
    /// Robot cycles since lwr-sim started.
    pub cycle: u64,
    /// The world's own clock (the pour's or the target path's time) \[s\].
    pub world_time_s: f64,
    /// The table's top: centre and size (its top face at `table_center.z`).
    pub table_center: [f64; 3],
    /// See `table_center`.
    pub table_size: [f64; 3],
    /// 1 when `target` holds the reaching target now.
    pub target_valid: u32,
    /// 1 when the cups are there (the pouring world).
    pub cups_valid: u32,
    /// The true target (not what the camera reports).
    pub target: [f64; 3],
    /// Cup A on the flange, in the flange's frame: its base centre and its unit axis.
    pub cup_a_base: [f64; 3],
    /// See `cup_a_base`.
    pub cup_a_axis: [f64; 3],
    /// Cup A's radius and height.
    pub cup_a_radius: f64,
    /// See `cup_a_radius`.
    pub cup_a_height: f64,
    /// Cup B's base centre (on the table), its true position.
    pub cup_b_base: [f64; 3],
    /// Cup B's radius and height.
    pub cup_b_radius: f64,
    /// See `cup_b_radius`.
    pub cup_b_height: f64,
    /// The balance's reading (what a client reads: its resolution and lag).
    pub balance_kg: f64,
    /// Corn in cup A, in cup B and spilled on the table.
    pub left_kg: f64,
    /// See `left_kg`.
    pub caught_kg: f64,
    /// See `left_kg`.
    pub spilled_kg: f64,
}

impl WorldView {
    /// All zero, no world, the current schema.
    pub fn empty() -> Self {
        Self {
            schema: SCHEMA,
            kind: WorldKind::None as u32,
            cycle: 0,
            world_time_s: 0.0,
            table_center: [0.0; 3],
            table_size: [0.0; 3],
            target_valid: 0,
            cups_valid: 0,
            target: [0.0; 3],
            cup_a_base: [0.0; 3],
            cup_a_axis: [0.0; 3],
            cup_a_radius: 0.0,
            cup_a_height: 0.0,
            cup_b_base: [0.0; 3],
            cup_b_radius: 0.0,
            cup_b_height: 0.0,
            balance_kg: 0.0,
            left_kg: 0.0,
            caught_kg: 0.0,
            spilled_kg: 0.0,
        }
    }

    /// Why a reader should not draw it: another schema, an unknown kind, a non-finite
    /// number.
    pub fn check(&self) -> Result<WorldKind, String> {
        if self.schema != SCHEMA {
            return Err(format!("world view of schema {} (this build reads {SCHEMA})", self.schema));
        }
        let kind = match self.kind {
            0 => WorldKind::None,
            1 => WorldKind::ReachTarget,
            2 => WorldKind::Pour,
            k => return Err(format!("unknown world kind {k}")),
        };
        let numbers = [self.world_time_s, self.cup_a_radius, self.cup_a_height, self.cup_b_radius, self.cup_b_height]
            .into_iter()
            .chain([self.balance_kg, self.left_kg, self.caught_kg, self.spilled_kg])
            .chain(self.table_center.into_iter().chain(self.table_size).chain(self.target))
            .chain(self.cup_a_base.into_iter().chain(self.cup_a_axis).chain(self.cup_b_base));
        if numbers.clone().any(|v| !v.is_finite()) {
            return Err("a non-finite number in the world view".into());
        }
        Ok(kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_world_view_is_checked_before_it_is_drawn() {
        let mut w = WorldView::empty();
        assert_eq!(w.check(), Ok(WorldKind::None));
        w.kind = 2;
        assert_eq!(w.check(), Ok(WorldKind::Pour));
        w.kind = 9;
        assert!(w.check().unwrap_err().contains("kind 9"));
        w.kind = 1;
        w.cup_b_base[1] = f64::NAN;
        assert!(w.check().is_err());
        w.cup_b_base[1] = 0.0;
        w.schema = 3;
        assert!(w.check().unwrap_err().contains("schema 3"));
    }
}
