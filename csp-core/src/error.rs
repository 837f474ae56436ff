//! Small error kinds of the core, usable without alloc.

/// Why an evaluation could not run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum EvalError {
    /// The observation has the wrong number of values.
    ObservationLength,
    /// An observation value is NaN or infinite.
    NonFiniteObservation {
        /// Position of the first such value.
        index: u16,
    },
    /// The weight, mask or bias slice has the wrong length for the architecture.
    ParamLength,
    /// The output slice has the wrong number of values.
    OutputLength,
    /// No policy with that index or context id exists.
    NoSuchPolicy,
    /// The formula overflowed into NaN for this (finite but huge) observation.
    NonFiniteAction {
        /// The action dimension.
        dim: u16,
    },
}

impl core::fmt::Display for EvalError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            EvalError::ObservationLength => write!(f, "observation has the wrong length"),
            EvalError::NonFiniteObservation { index } => {
                write!(f, "observation value {index} is not finite")
            }
            EvalError::ParamLength => write!(f, "parameter slices do not fit the architecture"),
            EvalError::OutputLength => write!(f, "output slice has the wrong length"),
            EvalError::NoSuchPolicy => write!(f, "no policy with that index or context"),
            EvalError::NonFiniteAction { dim } => {
                write!(
                    f,
                    "action {dim} is not finite (the observation is out of range)"
                )
            }
        }
    }
}

impl core::error::Error for EvalError {}

/// A fixed capacity was too small: the value is returned to the caller, nothing was stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum CapacityError {
    /// Too many policies for the bank's policy capacity.
    Policies,
    /// Too many action programs, nodes, units or terms for the bank's pool capacity.
    Pool,
    /// Too many context values (see [`crate::bank::MAX_CONTEXT_VALUES`]).
    ContextValues,
    /// Too many action dimensions (see [`crate::bank::MAX_ACTIONS`]).
    Actions,
}

impl core::fmt::Display for CapacityError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let what = match self {
            CapacityError::Policies => "policies",
            CapacityError::Pool => "program entries",
            CapacityError::ContextValues => "context values",
            CapacityError::Actions => "action dimensions",
        };
        write!(f, "bank capacity exceeded: too many {what}")
    }
}

impl core::error::Error for CapacityError {}
