//! Physical properties a user sets per object (`--object-props FILE`): friction, density or
//! mass, restitution, fixed — a TOML or JSON table keyed by object name, `default` for all.
//!
//! ```toml
//! [default]
//! friction = 0.6
//!
//! [block]
//! mass = 0.12        # kg; or density = 500 (kg/m³, times the mesh volume)
//! restitution = 0.1
//! ```

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use super::model::WorldObject;
use crate::SimError;

/// One object's properties; a field left out keeps what the build chose.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectProps {
    /// Coulomb friction coefficient (≥ 0).
    pub friction: Option<f64>,
    /// Density, kg/m³ (mass = density × mesh volume); not together with `mass`.
    pub density: Option<f64>,
    /// Mass, kg.
    pub mass: Option<f64>,
    /// Restitution, 0–1.
    pub restitution: Option<f64>,
    /// Never moves.
    pub fixed: Option<bool>,
}

/// Properties by object name; the key `default` applies to every object first.
pub type ObjectPropsTable = BTreeMap<String, ObjectProps>;

fn check(file: &str, name: &str, p: &ObjectProps) -> Result<(), SimError> {
    let bad = |problem: String| SimError::InvalidObject {
        object: name.to_string(),
        problem: format!("{file}: {problem}"),
    };
    let positive = |what: &str, v: Option<f64>| match v {
        Some(x) if !(x.is_finite() && x > 0.0) => {
            Err(bad(format!("{what} must be positive, not {x}")))
        }
        _ => Ok(()),
    };
    positive("density", p.density)?;
    positive("mass", p.mass)?;
    if p.density.is_some() && p.mass.is_some() {
        return Err(bad("give density or mass, not both".into()));
    }
    if let Some(f) = p.friction
        && !(f.is_finite() && f >= 0.0)
    {
        return Err(bad(format!("friction must be at least 0, not {f}")));
    }
    if let Some(r) = p.restitution
        && !(0.0..=1.0).contains(&r)
    {
        return Err(bad(format!("restitution must be within 0–1, not {r}")));
    }
    Ok(())
}

/// Reads a properties table from a `.toml` or `.json` file, checked.
pub fn read_object_props(path: &Path) -> Result<ObjectPropsTable, SimError> {
    let file = path.display().to_string();
    let bad = |problem: String| SimError::InvalidObject {
        object: "object properties".into(),
        problem: format!("{file}: {problem}"),
    };
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let table: ObjectPropsTable = if path.extension().is_some_and(|e| e == "json") {
        serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?
    } else {
        toml::from_str(&text).map_err(|e| bad(e.to_string()))?
    };
    for (name, p) in &table {
        check(&file, name, p)?;
    }
    Ok(table)
}

/// Applies `table` to `objects` (`default` first, then each object's own entry); returns a
/// warning for every name that matches no object.
pub fn apply_object_props(objects: &mut [WorldObject], table: &ObjectPropsTable) -> Vec<String> {
    let apply = |o: &mut WorldObject, p: &ObjectProps| {
        if let Some(f) = p.friction {
            o.record.friction = f;
        }
        if let Some(d) = p.density {
            o.record.mass = d * o.record.volume;
        }
        if let Some(m) = p.mass {
            o.record.mass = m;
        }
        if let Some(r) = p.restitution {
            o.record.restitution = r;
        }
        if let Some(f) = p.fixed {
            o.record.fixed = f;
        }
    };
    for o in objects.iter_mut() {
        if let Some(p) = table.get("default") {
            apply(o, p);
        }
        if let Some(p) = table.get(&o.record.name) {
            let p = p.clone();
            apply(o, &p);
        }
    }
    table
        .keys()
        .filter(|k| *k != "default" && !objects.iter().any(|o| &o.record.name == *k))
        .map(|k| {
            let names: Vec<&str> = objects.iter().map(|o| o.record.name.as_str()).collect();
            format!(
                "object properties name {k:?}, which is not an object of this world (its objects: {})",
                names.join(", ")
            )
        })
        .collect()
}
