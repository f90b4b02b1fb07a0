//! Weights as safetensors, laid out as PyTorch's `state_dict()` of the reference module in
//! `tests/python/neural_torch.py` (`ShoalNet`):
//!
//! ```text
//! nets.{k}.layers.{l}.weight   [out, in]   (nn.Linear: row-major, y = W x + b)
//! nets.{k}.layers.{l}.bias     [out]
//! input_mean, input_std        [inputs]    (registered buffers)
//! output_mean, output_std      [4]
//! ```
//!
//! `k` is 0..4 for per-DOF (network k predicts DOF k) and 0 for joint. F64 on write; F64 or
//! F32 accepted on read. The string metadata (`__metadata__`) carries what the tensors do
//! not: `format` = `shoal-neural-v1`, `architecture` (`per-dof`/`joint`), `activation`,
//! `input_kind` (`thrust`/`rotor`), `hidden` (comma-separated widths); `inputs` follows from
//! `input_mean`. Every tensor is checked against the shapes the metadata implies, and an
//! error names the first tensor that is missing, extra, mis-shaped, of another dtype or
//! non-finite.
//!
//! An ensemble file holds each member's tensors under `members.{m}.`, e.g.
//! `members.0.nets.0.layers.0.weight` to `members.4.output_std`: the `state_dict()` of a
//! module with an `nn.ModuleList` named `members` (`ShoalEnsemble` in the same script). Its
//! metadata adds `members` (the count) to the members' shared spec. A file without `members` is a
//! single network; [`Network::load`] refuses an ensemble rather than take one member.

use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::activation::Activation;
use crate::error::NeuralError;
use crate::network::{Architecture, InputKind, Mlp, Network, NetworkSpec, Normalisation, OUTPUTS};

/// The `format` metadata value of this layout.
pub const FORMAT: &str = "shoal-neural-v1";

fn weight_name(prefix: &str, k: usize, l: usize) -> String {
    format!("{prefix}nets.{k}.layers.{l}.weight")
}

fn bias_name(prefix: &str, k: usize, l: usize) -> String {
    format!("{prefix}nets.{k}.layers.{l}.bias")
}

/// The tensor-name prefix of member `m` of an ensemble file: `members.{m}.`, as a PyTorch
/// `nn.ModuleList` named `members` writes it.
fn member_prefix(m: usize) -> String {
    format!("members.{m}.")
}

fn le_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Network {
    /// The safetensors bytes of this network.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, NeuralError> {
        let mut owned = self.tensors("");
        Ok(serialize_sorted(&mut owned, &self.metadata()))
    }

    /// The tensors of this network, each name prefixed with `prefix`.
    fn tensors(&self, prefix: &str) -> Vec<(String, Vec<usize>, Vec<u8>)> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        let sizes = self.spec.layer_sizes();
        for (k, net) in self.nets.iter().enumerate() {
            for (l, &(w, b)) in net.offsets.iter().enumerate() {
                let (i_n, o_n) = (sizes[l], sizes[l + 1]);
                owned.push((
                    weight_name(prefix, k, l),
                    vec![o_n, i_n],
                    le_bytes(&net.params[w..b]),
                ));
                owned.push((
                    bias_name(prefix, k, l),
                    vec![o_n],
                    le_bytes(&net.params[b..b + o_n]),
                ));
            }
        }
        let n = &self.norm;
        let buffers = [
            ("input_mean", &n.input_mean[..]),
            ("input_std", &n.input_std[..]),
            ("output_mean", &n.output_mean[..]),
            ("output_std", &n.output_std[..]),
        ];
        for (name, values) in buffers {
            owned.push((
                format!("{prefix}{name}"),
                vec![values.len()],
                le_bytes(values),
            ));
        }
        owned
    }

    /// The string metadata of this network's spec.
    fn metadata(&self) -> Vec<(&'static str, String)> {
        let hidden = self
            .spec
            .hidden
            .iter()
            .map(|h| h.to_string())
            .collect::<Vec<_>>()
            .join(",");
        vec![
            ("activation", self.spec.activation.name().to_owned()),
            ("architecture", self.spec.architecture.name().to_owned()),
            ("format", FORMAT.to_owned()),
            ("hidden", hidden),
            ("input_kind", self.spec.input_kind.name().to_owned()),
        ]
    }

    /// Writes the network to `path` (safetensors).
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), NeuralError> {
        write(path.as_ref(), &self.to_safetensors()?)
    }

    /// Reads a network from a safetensors file (ours or one saved from PyTorch with the same
    /// names, see the module docs). An ensemble file is refused (see
    /// [`Network::load_ensemble`]).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, NeuralError> {
        Self::from_safetensors(&read(path.as_ref())?)
    }

    /// Parses safetensors bytes; see [`Network::load`].
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, NeuralError> {
        let mut members = Self::ensemble_from_safetensors(bytes)?;
        if members.len() != 1 {
            return Err(NeuralError::Metadata {
                key: "members",
                message: format!(
                    "the file holds an ensemble of {} networks, not one network \
                     (NeuralModel::load and Network::load_ensemble read ensembles)",
                    members.len()
                ),
            });
        }
        Ok(members.remove(0))
    }

    /// The safetensors bytes of an ensemble: member `m`'s tensors under `members.{m}.`
    /// and the metadata `members` = the count, besides the members' shared spec (one
    /// member is written as a plain single-network file). Members must share their spec.
    pub fn ensemble_to_safetensors(members: &[Network]) -> Result<Vec<u8>, NeuralError> {
        match members {
            [] => Err(NeuralError::InvalidSpec(
                "an ensemble needs at least one network".into(),
            )),
            [one] => one.to_safetensors(),
            [first, rest @ ..] => {
                if let Some(m) = rest.iter().position(|n| n.spec != first.spec) {
                    return Err(NeuralError::InvalidSpec(format!(
                        "ensemble member {} has another spec than member 0 ({:?} vs {:?})",
                        m + 1,
                        rest[m].spec,
                        first.spec
                    )));
                }
                let mut owned: Vec<_> = members
                    .iter()
                    .enumerate()
                    .flat_map(|(m, n)| n.tensors(&member_prefix(m)))
                    .collect();
                let mut metadata = first.metadata();
                metadata.push(("members", members.len().to_string()));
                Ok(serialize_sorted(&mut owned, &metadata))
            }
        }
    }

    /// Writes an ensemble to `path`; see [`Network::ensemble_to_safetensors`].
    pub fn save_ensemble(members: &[Network], path: impl AsRef<Path>) -> Result<(), NeuralError> {
        write(path.as_ref(), &Self::ensemble_to_safetensors(members)?)
    }

    /// Reads the members of an ensemble file, or a single-network file as an ensemble of
    /// one.
    pub fn load_ensemble(path: impl AsRef<Path>) -> Result<Vec<Self>, NeuralError> {
        Self::ensemble_from_safetensors(&read(path.as_ref())?)
    }

    /// Parses safetensors bytes; see [`Network::load_ensemble`].
    pub fn ensemble_from_safetensors(bytes: &[u8]) -> Result<Vec<Self>, NeuralError> {
        let (_, header) =
            SafeTensors::read_metadata(bytes).map_err(|e| NeuralError::Format(e.to_string()))?;
        let tensors =
            SafeTensors::deserialize(bytes).map_err(|e| NeuralError::Format(e.to_string()))?;
        let empty = HashMap::new();
        let meta = header.metadata().as_ref().unwrap_or(&empty);
        let get = |key: &'static str| {
            meta.get(key).ok_or_else(|| NeuralError::Metadata {
                key,
                message: "missing (see docs/neural.md for the metadata a model needs)".into(),
            })
        };
        let format = get("format")?;
        if format != FORMAT {
            return Err(NeuralError::Metadata {
                key: "format",
                message: format!("{format:?}, expected {FORMAT:?}"),
            });
        }
        let parse_err =
            |key: &'static str| move |message: String| NeuralError::Metadata { key, message };
        // Absent in a single-network file; its tensors have no prefix.
        let prefixes: Vec<String> = match meta.get("members") {
            None => vec![String::new()],
            Some(count) => match count.parse::<usize>() {
                Ok(n) if n >= 1 => (0..n).map(member_prefix).collect(),
                _ => {
                    return Err(NeuralError::Metadata {
                        key: "members",
                        message: format!("{count:?}, expected a count of at least 1"),
                    });
                }
            },
        };
        let architecture: Architecture = get("architecture")?
            .parse()
            .map_err(parse_err("architecture"))?;
        let activation: Activation = get("activation")?
            .parse()
            .map_err(parse_err("activation"))?;
        let input_kind: InputKind = get("input_kind")?
            .parse()
            .map_err(parse_err("input_kind"))?;
        let hidden = get("hidden")?
            .split(',')
            .map(|s| s.trim().parse::<usize>())
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| NeuralError::Metadata {
                key: "hidden",
                message: format!("expected comma-separated widths: {e}"),
            })?;
        let inputs = tensor_shape(&tensors, &format!("{}input_mean", prefixes[0]))?
            .first()
            .copied()
            .unwrap_or(0);
        let spec = NetworkSpec {
            architecture,
            activation,
            input_kind,
            inputs,
            hidden,
        };
        spec.validate()?;

        // The exact set of tensors this spec has, with shapes, for every member.
        let sizes = spec.layer_sizes();
        let (count, _) = architecture.layout();
        let mut expected: Vec<(String, Vec<usize>)> = Vec::new();
        for prefix in &prefixes {
            for k in 0..count {
                for l in 0..sizes.len() - 1 {
                    expected.push((weight_name(prefix, k, l), vec![sizes[l + 1], sizes[l]]));
                    expected.push((bias_name(prefix, k, l), vec![sizes[l + 1]]));
                }
            }
            for name in ["input_mean", "input_std"] {
                expected.push((format!("{prefix}{name}"), vec![inputs]));
            }
            for name in ["output_mean", "output_std"] {
                expected.push((format!("{prefix}{name}"), vec![OUTPUTS]));
            }
        }
        let mut names: Vec<&str> = tensors.names();
        names.sort_unstable();
        if let Some(extra) = names
            .iter()
            .find(|n| !expected.iter().any(|(e, _)| e == *n))
        {
            return Err(NeuralError::UnexpectedTensor {
                name: (*extra).to_owned(),
                architecture: architecture.name().to_owned(),
            });
        }
        let mut values: HashMap<String, Vec<f64>> = HashMap::new();
        for (name, shape) in &expected {
            let view = tensors
                .tensor(name)
                .map_err(|_| NeuralError::MissingTensor { name: name.clone() })?;
            if view.shape() != shape.as_slice() {
                return Err(NeuralError::Shape {
                    name: name.clone(),
                    expected: shape.clone(),
                    found: view.shape().to_vec(),
                });
            }
            let data = decode(name, &view)?;
            if !data.iter().all(|v| v.is_finite()) {
                return Err(NeuralError::NonFinite { name: name.clone() });
            }
            values.insert(name.clone(), data);
        }
        let mut take = |name: &str| values.remove(name).unwrap_or_default();
        let mut members = Vec::with_capacity(prefixes.len());
        for prefix in &prefixes {
            let mut nets = Vec::with_capacity(count);
            for k in 0..count {
                let mut mlp = Mlp::zeros(&sizes);
                for l in 0..sizes.len() - 1 {
                    let (w, b) = mlp.offsets[l];
                    let o_n = sizes[l + 1];
                    mlp.params[w..b].copy_from_slice(&take(&weight_name(prefix, k, l)));
                    mlp.params[b..b + o_n].copy_from_slice(&take(&bias_name(prefix, k, l)));
                }
                mlp.refresh();
                nets.push(mlp);
            }
            let out4 = |v: Vec<f64>| -> [f64; OUTPUTS] { std::array::from_fn(|i| v[i]) };
            let norm = Normalisation {
                input_mean: take(&format!("{prefix}input_mean")),
                input_std: take(&format!("{prefix}input_std")),
                output_mean: out4(take(&format!("{prefix}output_mean"))),
                output_std: out4(take(&format!("{prefix}output_std"))),
            };
            norm.validate(inputs)?;
            members.push(Network::from_parts(spec.clone(), norm, nets));
        }
        Ok(members)
    }
}

fn read(path: &Path) -> Result<Vec<u8>, NeuralError> {
    std::fs::read(path).map_err(|source| NeuralError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn write(path: &Path, bytes: &[u8]) -> Result<(), NeuralError> {
    std::fs::write(path, bytes).map_err(|source| NeuralError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// The safetensors layout written by hand (8-byte little-endian header length, JSON header,
/// data), because `safetensors::serialize` takes the metadata as a `HashMap` and writes it
/// in the map's random iteration order: the same weights would give different bytes. Here
/// tensors and metadata keys are sorted, so the same network always gives the same file.
/// The header is padded with spaces to a multiple of 8 bytes, as the reference writer does.
fn serialize_sorted(
    tensors: &mut [(String, Vec<usize>, Vec<u8>)],
    metadata: &[(&str, String)],
) -> Vec<u8> {
    fn quote(s: &str) -> String {
        let mut out = String::with_capacity(s.len() + 2);
        out.push('"');
        for c in s.chars() {
            match c {
                '"' => out.push_str("\\\""),
                '\\' => out.push_str("\\\\"),
                c if (c as u32) < 0x20 => out.push_str(&format!("\\u{:04x}", c as u32)),
                c => out.push(c),
            }
        }
        out.push('"');
        out
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    let mut meta: Vec<_> = metadata.iter().collect();
    meta.sort_by_key(|(k, _)| *k);
    let mut header = String::from("{\"__metadata__\":{");
    header.push_str(
        &meta
            .iter()
            .map(|(k, v)| format!("{}:{}", quote(k), quote(v)))
            .collect::<Vec<_>>()
            .join(","),
    );
    header.push('}');
    let mut offset = 0usize;
    for (name, shape, data) in tensors.iter() {
        let dims = shape
            .iter()
            .map(|d| d.to_string())
            .collect::<Vec<_>>()
            .join(",");
        header.push_str(&format!(
            ",{}:{{\"dtype\":\"F64\",\"shape\":[{dims}],\"data_offsets\":[{offset},{}]}}",
            quote(name),
            offset + data.len()
        ));
        offset += data.len();
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut out = Vec::with_capacity(8 + header.len() + offset);
    out.extend_from_slice(&(header.len() as u64).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for (_, _, data) in tensors.iter() {
        out.extend_from_slice(data);
    }
    out
}

fn tensor_shape(tensors: &SafeTensors<'_>, name: &str) -> Result<Vec<usize>, NeuralError> {
    tensors
        .tensor(name)
        .map(|v| v.shape().to_vec())
        .map_err(|_| NeuralError::MissingTensor { name: name.into() })
}

fn decode(name: &str, view: &TensorView<'_>) -> Result<Vec<f64>, NeuralError> {
    let data = view.data();
    match view.dtype() {
        Dtype::F64 => Ok(data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect()),
        Dtype::F32 => Ok(data
            .chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
            .collect()),
        other => Err(NeuralError::Dtype {
            name: name.to_owned(),
            found: format!("{other:?}"),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net(arch: Architecture) -> Network {
        let spec = NetworkSpec {
            architecture: arch,
            hidden: vec![6, 5],
            ..NetworkSpec::default()
        };
        Network::new(spec, Normalisation::identity(8), 4).unwrap()
    }

    /// Re-serialises `bytes` with one tensor replaced (or removed when `data` is None).
    fn edit(bytes: &[u8], name: &str, edit: Option<(Dtype, Vec<usize>, Vec<u8>)>) -> Vec<u8> {
        let (_, header) = SafeTensors::read_metadata(bytes).unwrap();
        let st = SafeTensors::deserialize(bytes).unwrap();
        let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .filter(|(n, _)| n != name)
            .map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec()))
            .collect();
        if let Some((dtype, shape, data)) = edit {
            owned.push((name.to_owned(), dtype, shape, data));
        }
        let views: Vec<_> = owned
            .iter()
            .map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap()))
            .collect();
        safetensors::serialize(views, header.metadata().clone()).unwrap()
    }

    #[test]
    fn round_trip_is_exact() {
        for arch in Architecture::ALL {
            let a = net(arch);
            let b = Network::from_safetensors(&a.to_safetensors().unwrap()).unwrap();
            assert_eq!(a, b);
        }
    }

    fn member(seed: u64) -> Network {
        let spec = NetworkSpec {
            hidden: vec![6, 5],
            ..NetworkSpec::default()
        };
        Network::new(spec, Normalisation::identity(8), seed).unwrap()
    }

    #[test]
    fn ensembles_round_trip_under_member_prefixes() {
        let members = vec![member(1), member(2), member(3)];
        let bytes = Network::ensemble_to_safetensors(&members).unwrap();
        assert_eq!(Network::ensemble_from_safetensors(&bytes).unwrap(), members);
        let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
        assert_eq!(header.metadata().as_ref().unwrap()["members"], "3");
        let st = SafeTensors::deserialize(&bytes).unwrap();
        assert!(st.tensor("members.2.nets.3.layers.2.bias").is_ok());
        assert!(st.tensor("members.0.input_std").is_ok());
        // One network, one way: a plain file is an ensemble of one, and an ensemble of one
        // is written as a plain file.
        let one = member(4);
        let plain = one.to_safetensors().unwrap();
        assert!(Network::ensemble_to_safetensors(std::slice::from_ref(&one)).unwrap() == plain);
        assert_eq!(
            Network::ensemble_from_safetensors(&plain).unwrap(),
            vec![one]
        );
        // A reader of one network refuses an ensemble rather than take one member.
        let err = Network::from_safetensors(&bytes).unwrap_err().to_string();
        assert!(
            err.contains("members") && err.contains("ensemble of 3"),
            "{err}"
        );
    }

    #[test]
    fn bad_ensembles_are_rejected_naming_what_is_wrong() {
        assert!(Network::ensemble_to_safetensors(&[]).is_err());
        let joint = net(Architecture::Joint);
        let err = Network::ensemble_to_safetensors(&[member(1), joint])
            .unwrap_err()
            .to_string();
        assert!(err.contains("member 1 has another spec"), "{err}");
        let bytes = Network::ensemble_to_safetensors(&[member(1), member(2)]).unwrap();
        let err = Network::ensemble_from_safetensors(&edit(
            &bytes,
            "members.1.nets.0.layers.0.weight",
            None,
        ))
        .unwrap_err()
        .to_string();
        assert_eq!(err, "tensor members.1.nets.0.layers.0.weight is missing");
        // A tensor without a member prefix in an ensemble file is not part of it.
        let stray = edit(
            &bytes,
            "input_mean",
            Some((Dtype::F64, vec![8], vec![0; 64])),
        );
        let err = Network::ensemble_from_safetensors(&stray)
            .unwrap_err()
            .to_string();
        assert!(err.contains("unexpected tensor input_mean"), "{err}");
        for count in ["0", "two"] {
            let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
            let mut meta = header.metadata().clone().unwrap();
            meta.insert("members".into(), count.into());
            let st = SafeTensors::deserialize(&bytes).unwrap();
            let rewritten = safetensors::serialize(st.tensors(), Some(meta)).unwrap();
            let err = Network::ensemble_from_safetensors(&rewritten)
                .unwrap_err()
                .to_string();
            assert!(err.starts_with("metadata members:"), "{err}");
        }
    }

    #[test]
    fn the_same_network_gives_the_same_bytes() {
        let a = net(Architecture::PerDof);
        let first = a.to_safetensors().unwrap();
        for _ in 0..5 {
            assert!(a.clone().to_safetensors().unwrap() == first);
        }
    }

    #[test]
    fn f32_tensors_are_widened() {
        let a = net(Architecture::Joint);
        let bytes = a.to_safetensors().unwrap();
        let f32s: Vec<u8> = a.nets[0].params[..6 * 8]
            .iter()
            .flat_map(|v| (*v as f32).to_le_bytes())
            .collect();
        let b = Network::from_safetensors(&edit(
            &bytes,
            "nets.0.layers.0.weight",
            Some((Dtype::F32, vec![6, 8], f32s)),
        ))
        .unwrap();
        assert!((b.nets[0].params[3] - a.nets[0].params[3]).abs() < 1e-7);
    }

    #[test]
    fn wrong_files_are_rejected_naming_the_tensor() {
        let bytes = net(Architecture::PerDof).to_safetensors().unwrap();
        let name = "nets.2.layers.1.weight";
        let cases = [
            (
                edit(&bytes, name, None),
                "tensor nets.2.layers.1.weight is missing",
            ),
            (
                edit(
                    &bytes,
                    name,
                    Some((Dtype::F64, vec![5, 7], vec![0; 5 * 7 * 8])),
                ),
                "tensor nets.2.layers.1.weight has shape [5, 7], expected [5, 6]",
            ),
            (
                edit(
                    &bytes,
                    name,
                    Some((Dtype::F16, vec![5, 6], vec![0; 5 * 6 * 2])),
                ),
                "tensor nets.2.layers.1.weight has dtype F16",
            ),
            (
                edit(
                    &bytes,
                    "nets.4.layers.0.weight",
                    Some((Dtype::F64, vec![1], vec![0; 8])),
                ),
                "unexpected tensor nets.4.layers.0.weight",
            ),
            (
                edit(
                    &bytes,
                    "input_std",
                    Some((Dtype::F64, vec![8], le_bytes(&[0.0; 8]))),
                ),
                "input_std must be finite and > 0",
            ),
            (
                edit(
                    &bytes,
                    "output_mean",
                    Some((Dtype::F64, vec![4], le_bytes(&[f64::NAN; 4]))),
                ),
                "tensor output_mean holds non-finite values",
            ),
        ];
        for (file, message) in cases {
            let err = Network::from_safetensors(&file).unwrap_err().to_string();
            assert!(err.contains(message), "{err:?} lacks {message:?}");
        }
        let no_meta = {
            let st = SafeTensors::deserialize(&bytes).unwrap();
            let views: Vec<_> = st.tensors();
            safetensors::serialize(views, None).unwrap()
        };
        let err = Network::from_safetensors(&no_meta).unwrap_err().to_string();
        assert!(err.contains("metadata format: missing"), "{err}");
    }
}
