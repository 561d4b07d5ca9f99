//! export › graph: a small builder of ONNX graphs — nodes with fresh names, constants as
//! initializers — and the exact integer arithmetic the in-graph encoding is made of.
//!
//! The encoding's building blocks use only operators MathWorks documents `importNetworkFromONNX`
//! as turning into built-in layers (`Gemm` → `fullyConnectedLayer`, `Relu`, `Add`, `Sub`, `Mul`,
//! `Concat`, `Div`; no MATLAB here has imported them): a linear map of the input by a constant matrix, and two piecewise-linear
//! functions of an integer `d`, exact in f32 for the small integers positions are:
//!
//! - `[d = 0]` = relu(d + 1) − 2·relu(d) + relu(d − 1) (1 at 0, 0 at every other integer);
//! - `[d ≥ 1]` = relu(d) − relu(d − 1) (0 for d ≤ 0, 1 for d ≥ 1).
//!
//! Every intermediate value is an integer below 2¹⁶ and every constant 0, ±1 or an integer
//! offset, so each product and sum is exact whatever order a runtime sums in.

use super::onnx::{
    AttributeProto, NodeProto, TensorProto, attr_int, attr_ints, f32_tensor, i64_tensor,
};

/// A graph under construction: its nodes in topological order and its constants.
#[derive(Default)]
pub struct Builder {
    /// The nodes, in the order they were added (each reads only earlier values).
    pub nodes: Vec<NodeProto>,
    /// The constants.
    pub initializers: Vec<TensorProto>,
    count: usize,
}

/// A tensor of the graph: its name and its width (the size of its last axis; every tensor
/// the builder makes is `[batch, width]`).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Value {
    /// Its name in the graph.
    pub name: String,
    /// Its columns.
    pub width: usize,
}

impl Value {
    /// The graph input or value `name` of `width` columns.
    pub fn new(name: &str, width: usize) -> Value {
        Value {
            name: name.into(),
            width,
        }
    }
}

/// One output column of a [`Linear`] map: Σ coef · input[column] + offset.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Column {
    /// (input column, coefficient) terms.
    pub terms: Vec<(usize, f32)>,
    /// The constant added.
    pub offset: f32,
}

impl Column {
    /// input[a] − input[b] + offset.
    pub fn diff(a: usize, b: usize, offset: f32) -> Column {
        Column {
            terms: vec![(a, 1.0), (b, -1.0)],
            offset,
        }
    }

    /// input[a] + offset.
    pub fn shift(a: usize, offset: f32) -> Column {
        Column {
            terms: vec![(a, 1.0)],
            offset,
        }
    }

    /// Σ input[i] over `columns`.
    pub fn sum(columns: impl IntoIterator<Item = usize>) -> Column {
        Column {
            terms: columns.into_iter().map(|c| (c, 1.0)).collect(),
            offset: 0.0,
        }
    }
}

impl Builder {
    /// A fresh name `{hint}_{k}`.
    fn fresh(&mut self, hint: &str) -> String {
        self.count += 1;
        format!("{hint}_{}", self.count)
    }

    /// A float constant of shape `dims` (row-major `values`), named after `hint`.
    pub fn constant(&mut self, hint: &str, dims: &[usize], values: &[f32]) -> String {
        let name = self.fresh(hint);
        self.initializers.push(f32_tensor(&name, dims, values));
        name
    }

    /// An int64 constant of shape `dims`.
    pub fn constant_i64(&mut self, hint: &str, dims: &[usize], values: &[i64]) -> String {
        let name = self.fresh(hint);
        self.initializers.push(i64_tensor(&name, dims, values));
        name
    }

    /// A float constant named exactly `name` (a critic's weights keep their checkpoint names).
    pub fn named_constant(&mut self, name: &str, dims: &[usize], values: &[f32]) {
        self.initializers.push(f32_tensor(name, dims, values));
    }

    /// Adds the node `op(inputs)` with `attrs`; its one output is `output`, or a fresh name.
    pub fn op(
        &mut self,
        op: &str,
        inputs: &[&str],
        attrs: Vec<AttributeProto>,
        output: Option<&str>,
    ) -> String {
        let node = self.fresh(op);
        let out = output.map_or_else(|| format!("{node}_out"), str::to_string);
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![out.clone()],
            name: Some(node),
            op_type: Some(op.into()),
            attribute: attrs,
        });
        out
    }

    /// The constant matrix A (`[x.width, columns.len()]`) of the linear map whose output
    /// columns are `columns`, and their offsets.
    fn matrix(&mut self, x: &Value, columns: &[Column]) -> (String, Vec<f32>) {
        let (rows, cols) = (x.width, columns.len());
        let mut a = vec![0.0f32; rows * cols];
        for (j, col) in columns.iter().enumerate() {
            for &(i, coef) in &col.terms {
                assert!(i < rows, "column {j} reads input {i} of {rows}");
                a[i * cols + j] += coef;
            }
        }
        let offsets = columns.iter().map(|c| c.offset).collect();
        (self.constant("A", &[rows, cols], &a), offsets)
    }

    /// x · A + bias (`Gemm`).
    fn gemm(&mut self, x: &Value, a: &str, bias: &[f32], output: Option<&str>) -> Value {
        let c = self.constant("c", &[bias.len()], bias);
        let name = self.op("Gemm", &[&x.name, a, &c], vec![], output);
        Value {
            name,
            width: bias.len(),
        }
    }

    /// x · A + c for the linear map whose output columns are `columns` (`Gemm` with a
    /// constant `[x.width, columns.len()]` matrix and bias).
    pub fn linear(&mut self, x: &Value, columns: &[Column], output: Option<&str>) -> Value {
        let (a, offsets) = self.matrix(x, columns);
        self.gemm(x, &a, &offsets, output)
    }

    /// relu(x · A + offsets + shift), the matrix A given.
    fn relu_of(&mut self, x: &Value, a: &str, offsets: &[f32], shift: f32) -> Value {
        let bias: Vec<f32> = offsets.iter().map(|c| c + shift).collect();
        let z = self.gemm(x, a, &bias, None);
        let name = self.op("Relu", &[&z.name], vec![], None);
        Value {
            name,
            width: z.width,
        }
    }

    /// `[d = 0]` of each column d of the linear map (integer d): 1 where it is 0, else 0.
    pub fn is_zero(&mut self, x: &Value, columns: &[Column]) -> Value {
        let (a, offsets) = self.matrix(x, columns);
        let up = self.relu_of(x, &a, &offsets, 1.0);
        let mid = self.relu_of(x, &a, &offsets, 0.0);
        let down = self.relu_of(x, &a, &offsets, -1.0);
        let outer = self.op("Add", &[&up.name, &down.name], vec![], None);
        let twice = self.op("Add", &[&mid.name, &mid.name], vec![], None);
        let name = self.op("Sub", &[&outer, &twice], vec![], None);
        Value {
            name,
            width: columns.len(),
        }
    }

    /// `[d ≥ 1]` of each column d of the linear map (integer d).
    pub fn at_least_one(&mut self, x: &Value, columns: &[Column]) -> Value {
        let (a, offsets) = self.matrix(x, columns);
        let d = self.relu_of(x, &a, &offsets, 0.0);
        let below = self.relu_of(x, &a, &offsets, -1.0);
        let name = self.op("Sub", &[&d.name, &below.name], vec![], None);
        Value {
            name,
            width: columns.len(),
        }
    }

    /// The columns of `parts` side by side (`Concat` on axis 1).
    pub fn concat(&mut self, parts: &[&Value], output: Option<&str>) -> Value {
        let names: Vec<&str> = parts.iter().map(|v| v.name.as_str()).collect();
        let name = self.op("Concat", &names, vec![attr_int("axis", 1)], output);
        Value {
            name,
            width: parts.iter().map(|v| v.width).sum(),
        }
    }

    /// The elementwise product of two values of one width.
    pub fn mul(&mut self, a: &Value, b: &Value) -> Value {
        assert_eq!(a.width, b.width, "Mul of {} and {}", a.name, b.name);
        let name = self.op("Mul", &[&a.name, &b.name], vec![], None);
        Value {
            name,
            width: a.width,
        }
    }

    /// `ReduceMax` over the columns, kept as one column.
    pub fn row_max(&mut self, x: &str) -> String {
        self.op(
            "ReduceMax",
            &[x],
            vec![attr_ints("axes", &[1]), attr_int("keepdims", 1)],
            None,
        )
    }
}
