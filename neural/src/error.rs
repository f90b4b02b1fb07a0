//! The crate's error type.

/// Why a model could not be built, loaded, saved or trained.
#[derive(Debug, thiserror::Error)]
pub enum NeuralError {
    /// A file could not be read or written.
    #[error("cannot access {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The operating-system error.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are not a safetensors file (or could not be serialised).
    #[error("safetensors: {0}")]
    Format(String),
    /// A metadata entry the model needs is missing or invalid.
    #[error("metadata {key}: {message}")]
    Metadata {
        /// The metadata key (`architecture`, `hidden`, ...).
        key: &'static str,
        /// What is wrong.
        message: String,
    },
    /// A tensor the architecture needs is not in the file.
    #[error("tensor {name} is missing")]
    MissingTensor {
        /// The tensor name, e.g. `nets.0.layers.1.weight`.
        name: String,
    },
    /// The file has a tensor this architecture does not have.
    #[error("unexpected tensor {name} (not part of a {architecture} model with these sizes)")]
    UnexpectedTensor {
        /// The tensor name.
        name: String,
        /// The architecture the metadata names.
        architecture: String,
    },
    /// A tensor has the wrong shape.
    #[error("tensor {name} has shape {found:?}, expected {expected:?}")]
    Shape {
        /// The tensor name.
        name: String,
        /// The shape the metadata implies.
        expected: Vec<usize>,
        /// The shape in the file.
        found: Vec<usize>,
    },
    /// A tensor has a dtype other than F64 or F32.
    #[error("tensor {name} has dtype {found}, expected F64 (or F32)")]
    Dtype {
        /// The tensor name.
        name: String,
        /// The dtype in the file.
        found: String,
    },
    /// A tensor holds NaN or infinity.
    #[error("tensor {name} holds non-finite values")]
    NonFinite {
        /// The tensor name.
        name: String,
    },
    /// The sizes, normalisation or options do not describe a usable network.
    #[error("invalid network: {0}")]
    InvalidSpec(String),
    /// A precision name other than `f64` or `f32`.
    #[error("unknown precision {0:?} (expected f64 or f32)")]
    UnknownPrecision(String),
    /// The model cannot be used as the EKF process model.
    #[error("not usable as the EKF process model: {0}")]
    Unsupported(String),
    /// A training log could not be read.
    #[error(transparent)]
    Log(#[from] shoal_protocol::ReadError),
    /// The logs do not give usable training data.
    #[error("training data: {0}")]
    Data(String),
}
