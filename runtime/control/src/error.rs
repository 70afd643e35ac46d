//! Settings out of their ranges: the error every settings type's `validate` returns and the
//! range checks behind it — a leaf module (it imports nothing of the crate), so that the
//! solvers' modules and [`crate::settings`] can both use it without importing each other.

/// A setting out of its range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// A value outside its documented range.
    #[error("`{field}` = {value} {requirement}")]
    Invalid {
        /// The settings field.
        field: &'static str,
        /// Its value, as written.
        value: String,
        /// What it must be.
        requirement: &'static str,
    },
    /// The horizon does not cover the samples a plan is applied for.
    #[error(
        "`horizon` = {horizon} is shorter than `m` = {m}: the plan must cover the samples it is applied for"
    )]
    HorizonBelowBudget {
        /// N.
        horizon: usize,
        /// m.
        m: usize,
    },
    /// The layouts handed to a controller are for another horizon than its settings.
    #[error("the layout is for horizon {layout}, the settings for {settings}")]
    LayoutHorizon {
        /// The layout's N.
        layout: usize,
        /// The settings' N.
        settings: usize,
    },
}

pub(crate) fn invalid(
    field: &'static str,
    value: impl std::fmt::Display,
    requirement: &'static str,
) -> SettingsError {
    SettingsError::Invalid {
        field,
        value: value.to_string(),
        requirement,
    }
}

pub(crate) fn check_positive(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be a finite number > 0"))
    }
}

pub(crate) fn check_nonnegative(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be a finite number >= 0"))
    }
}

pub(crate) fn check_at_least_one(field: &'static str, v: usize) -> Result<(), SettingsError> {
    if v >= 1 {
        Ok(())
    } else {
        Err(invalid(field, v, "must be at least 1"))
    }
}

/// N ≥ m ≥ 1.
pub(crate) fn check_budget(horizon: usize, m: usize) -> Result<(), SettingsError> {
    check_at_least_one("m", m)?;
    check_at_least_one("horizon", horizon)?;
    if horizon < m {
        return Err(SettingsError::HorizonBelowBudget { horizon, m });
    }
    Ok(())
}
