//! Writing ONNX graphs directly from weights (prost types re-exported by tract-onnx).
//!
//! burn's exporter lacks ConvTranspose and QOperator int8 (DESIGN.md), so the project writes
//! the exact graph it needs. The same builder makes the small fixture models of the tests.

use prost::Message;
use tract_onnx::pb::{
    self, AttributeProto, GraphProto, ModelProto, NodeProto, OperatorSetIdProto, TensorProto, TensorShapeProto,
    TypeProto, ValueInfoProto, attribute_proto::AttributeType, tensor_proto::DataType,
    tensor_shape_proto::dimension::Value as DimValue, type_proto,
};

/// The opset the project writes (QLinearConv and DepthToSpace CRD are both in 13).
pub const OPSET: i64 = 13;

/// A graph under construction.
#[derive(Debug, Default, Clone)]
pub struct GraphBuilder {
    graph: GraphProto,
    counter: usize,
}

/// A node attribute.
pub enum Attr<'a> {
    Int(&'a str, i64),
    Ints(&'a str, &'a [i64]),
    Float(&'a str, f32),
    Str(&'a str, &'a str),
}

fn value_info(name: &str, elem: DataType, shape: &[usize]) -> ValueInfoProto {
    let dims = shape
        .iter()
        .map(|&d| pb::tensor_shape_proto::Dimension { value: Some(DimValue::DimValue(d as i64)), ..Default::default() })
        .collect();
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto {
            value: Some(type_proto::Value::TensorType(type_proto::Tensor {
                elem_type: elem as i32,
                shape: Some(TensorShapeProto { dim: dims }),
            })),
            ..Default::default()
        }),
        ..Default::default()
    }
}

impl GraphBuilder {
    pub fn new(name: &str) -> Self {
        GraphBuilder { graph: GraphProto { name: name.into(), ..Default::default() }, counter: 0 }
    }

    /// A fresh tensor name with a readable prefix.
    pub fn fresh(&mut self, prefix: &str) -> String {
        self.counter += 1;
        format!("{prefix}_{}", self.counter)
    }

    pub fn input_f32(&mut self, name: &str, shape: &[usize]) {
        self.graph.input.push(value_info(name, DataType::Float, shape));
    }

    pub fn output_f32(&mut self, name: &str, shape: &[usize]) {
        self.graph.output.push(value_info(name, DataType::Float, shape));
    }

    /// A graph output without a declared type or shape (tract infers it).
    pub fn output_untyped(&mut self, name: &str) {
        self.graph.output.push(ValueInfoProto { name: name.into(), ..Default::default() });
    }

    fn initializer(&mut self, prefix: &str, dims: &[usize], data_type: DataType, raw: Vec<u8>) -> String {
        let name = self.fresh(prefix);
        self.graph.initializer.push(TensorProto {
            name: name.clone(),
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: data_type as i32,
            raw_data: raw,
            ..Default::default()
        });
        name
    }

    pub fn const_f32(&mut self, prefix: &str, dims: &[usize], data: &[f32]) -> String {
        self.initializer(prefix, dims, DataType::Float, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    pub fn const_i64(&mut self, prefix: &str, dims: &[usize], data: &[i64]) -> String {
        self.initializer(prefix, dims, DataType::Int64, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    pub fn const_i32(&mut self, prefix: &str, dims: &[usize], data: &[i32]) -> String {
        self.initializer(prefix, dims, DataType::Int32, data.iter().flat_map(|v| v.to_le_bytes()).collect())
    }

    pub fn const_u8(&mut self, prefix: &str, dims: &[usize], data: &[u8]) -> String {
        self.initializer(prefix, dims, DataType::Uint8, data.to_vec())
    }

    pub fn const_i8(&mut self, prefix: &str, dims: &[usize], data: &[i8]) -> String {
        self.initializer(prefix, dims, DataType::Int8, data.iter().map(|&v| v as u8).collect())
    }

    /// Adds a node; returns the name of its first output.
    pub fn node(&mut self, op: &str, inputs: &[&str], outputs: &[&str], attrs: &[Attr<'_>]) -> String {
        let attribute = attrs
            .iter()
            .map(|a| match *a {
                Attr::Int(n, i) => {
                    AttributeProto { name: n.into(), r#type: AttributeType::Int as i32, i, ..Default::default() }
                }
                Attr::Ints(n, v) => AttributeProto {
                    name: n.into(),
                    r#type: AttributeType::Ints as i32,
                    ints: v.to_vec(),
                    ..Default::default()
                },
                Attr::Float(n, f) => {
                    AttributeProto { name: n.into(), r#type: AttributeType::Float as i32, f, ..Default::default() }
                }
                Attr::Str(n, s) => AttributeProto {
                    name: n.into(),
                    r#type: AttributeType::String as i32,
                    s: s.as_bytes().to_vec(),
                    ..Default::default()
                },
            })
            .collect();
        let name = self.fresh(op);
        self.graph.node.push(NodeProto {
            name,
            op_type: op.into(),
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: outputs.iter().map(|s| s.to_string()).collect(),
            attribute,
            ..Default::default()
        });
        outputs.first().map(|s| s.to_string()).unwrap_or_default()
    }

    /// Adds a single-output node with a generated output name.
    pub fn op(&mut self, op: &str, inputs: &[&str], attrs: &[Attr<'_>]) -> String {
        let out = self.fresh(&op.to_lowercase());
        self.node(op, inputs, &[&out], attrs)
    }

    /// The serialised model.
    pub fn into_bytes(self, producer: &str) -> Vec<u8> {
        ModelProto {
            ir_version: 7,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: producer.into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(self.graph),
            ..Default::default()
        }
        .encode_to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tract_onnx::prelude::*;

    #[test]
    fn a_written_graph_runs_in_tract_with_the_expected_values() {
        // y = relu(x * w + b) as a 1x1 conv on [1, 2, 2, 2].
        let mut g = GraphBuilder::new("t");
        g.input_f32("x", &[1, 2, 2, 2]);
        let w = g.const_f32("w", &[1, 2, 1, 1], &[1.0, -2.0]);
        let b = g.const_f32("b", &[1], &[0.5]);
        let c = g.op("Conv", &["x", &w, &b], &[Attr::Ints("kernel_shape", &[1, 1])]);
        g.node("Relu", &[&c], &["y"], &[]);
        g.output_f32("y", &[1, 1, 2, 2]);
        let bytes = g.into_bytes("test");
        let model = tract_onnx::onnx().model_for_read(&mut bytes.as_slice()).unwrap().into_runnable().unwrap();
        let x = tract_ndarray::Array4::from_shape_vec((1, 2, 2, 2), vec![1.0f32, 2.0, 3.0, 4.0, 0.0, 1.0, 1.0, 1.0])
            .unwrap()
            .into_tensor();
        let y = model.run(tvec!(x.into())).unwrap();
        let v: Vec<f32> = y[0].try_as_plain_ram().unwrap().as_slice::<f32>().unwrap().to_vec();
        // 1*1 - 2*0 + 0.5, 2 - 2 + 0.5, 3 - 2 + 0.5, 4 - 2 + 0.5
        assert_eq!(v, vec![1.5, 0.5, 1.5, 2.5]);
    }
}
