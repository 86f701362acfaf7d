//! The command-mode handshake with the KRC's KRL program, as both configurations write it:
//! reblendd's `[robot.handshake]` and lwr-sim's `[fri.handshake]` (a preset by name, and
//! optional overrides in KRL's 1-based indices), validated into a
//! `reblend_lwr::fri::Handshake`.

use reblend_lwr::fri::{Handshake, Preset};
use serde::{Deserialize, Serialize};

/// A `handshake` table as written (every key optional, unknown keys refused).
#[derive(Debug, Default, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RawHandshake {
    /// `preset`: `"reblend"` (the default), `"kuka-first-app"` or `"centro-piaggio"`.
    pub preset: Option<String>,
    /// `index`: the request's KRL index, `$FRI_FRM_INT[index]` (1..16).
    pub index: Option<i64>,
    /// `cmd`: the value that asks for command mode.
    pub cmd: Option<i64>,
    /// `mon`: the value that asks for monitor mode.
    pub mon: Option<i64>,
}

/// Validates the table at `key` (`"robot.handshake"`, `"fri.handshake"`): the preset,
/// then each override, then the whole (no slot of reblend's own, distinct values).
pub fn handshake(key: &str, raw: &RawHandshake) -> Result<Handshake, String> {
    let name = raw.preset.as_deref().unwrap_or("reblend");
    let preset = Preset::parse(name).ok_or_else(|| {
        let names: Vec<String> = Preset::ALL.iter().map(|p| format!("{:?}", p.name())).collect();
        format!("{key}.preset = {name:?}: expected {}", names.join(", "))
    })?;
    let mut h = preset.handshake();
    if let Some(i) = raw.index {
        if !(1..=16).contains(&i) {
            return Err(format!("{key}.index = {i}: a KRL index, 1..16 ($FRI_FRM_INT[1..16])"));
        }
        h.request_index = (i - 1) as usize;
        h.check().map_err(|e| format!("{key}.index = {i}: {e}"))?;
    }
    let value = |k: &str, v: Option<i64>, default: i32| -> Result<i32, String> {
        v.map_or(Ok(default), |v| i32::try_from(v).map_err(|_| format!("{key}.{k} = {v}: a KRL INT (32 bits)")))
    };
    h.cmd = value("cmd", raw.cmd, h.cmd)?;
    h.mon = value("mon", raw.mon, h.mon)?;
    h.check().map_err(|e| format!("{key} (preset {name:?} with its overrides): {e}"))?;
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<Handshake, String> {
        let raw: RawHandshake = toml::from_str(text).map_err(|e| e.to_string())?;
        handshake("robot.handshake", &raw)
    }

    #[test]
    fn presets_by_name_with_overrides_in_krl_indices() {
        assert_eq!(parse(""), Ok(Preset::Reblend.handshake()));
        assert_eq!(parse("preset = \"centro-piaggio\"\n"), Ok(Preset::CentroPiaggio.handshake()));
        // Stanford's convention (facts S2): $FRI_FRM_INT[16], 10 start, 20 stop.
        let h = parse("preset = \"kuka-first-app\"\nindex = 16\ncmd = 10\nmon = 20\n").unwrap();
        assert_eq!((h.request_index, h.cmd, h.mon, h.ack), (15, 10, 20, None));
    }

    #[test]
    fn a_bad_preset_index_or_value_is_refused_naming_the_key() {
        let e = parse("preset = \"kuka\"\n").unwrap_err();
        assert!(e.contains("robot.handshake.preset = \"kuka\"") && e.contains("\"centro-piaggio\""), "{e}");
        for (i, why) in [
            (0, "1..16"),
            (17, "1..16"),
            (-3, "1..16"),
            (13, "timing stamp"),
            (14, "timing stamp"),
            (15, "motion flag"),
        ] {
            let e = parse(&format!("index = {i}\n")).unwrap_err();
            assert!(e.starts_with(&format!("robot.handshake.index = {i}: ")) && e.contains(why), "{i}: {e}");
        }
        let e = parse("preset = \"centro-piaggio\"\nindex = 1\n").unwrap_err();
        assert!(e.contains("robot.handshake.index = 1") && e.contains("strategy"), "{e}");
        let e = parse("cmd = 2\n").unwrap_err();
        assert!(e.contains("robot.handshake") && e.contains("cmd and mon are both 2"), "{e}");
        let e = parse("cmd = 0\nmon = 5\n").unwrap_err();
        assert!(e.contains("cmd = 0"), "{e}");
        let e = parse("cmd = 4294967296\n").unwrap_err();
        assert!(e.contains("robot.handshake.cmd = 4294967296"), "{e}");
        assert!(parse("port = 3\n").unwrap_err().contains("unknown field"));
    }
}
