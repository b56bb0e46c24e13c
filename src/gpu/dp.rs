//! The DP on the GPU path (shaders/dp_step.wgsl): the twin of `dp::run_batch`, held to it by
//! `validate --controller dp`. MODEL.md "DP on the GPU" describes the layout and its memory.
//!
//! A batch keeps every step's cost-to-go and level-set tables on the device: (J, psi) as two f32
//! per (variant, step 0..=K, engine layer, SoC point), then the points' SoCs in fixed point,
//! 8 ((K + 1) layers + 1) points bytes a variant.
//! The backward pass is one dispatch per step, from K - 1 down to 0, one invocation per
//! (variant, layer, point), a variant's padded to whole workgroups so that its points share the
//! step's candidates' SoC-free parts in workgroup memory, each reading step k + 1's slice and
//! writing step k's; the host writes
//! step K's (J = 0, psi = target - x). The forward pass then runs on the GPU too, one invocation
//! per variant over chunks of steps, re-optimising at the exact state with step k + 1's tables
//! (as `dp::solve_variant` does), and accumulates with the ECMS kernel's `apply`: the decisions
//! and the totals are the GPU path's own, folded into f64 chunk by chunk as on the ECMS path.
//! Storing the tables rather than a policy costs twice the memory of a u32 policy but lets the
//! forward pass choose at the exact SoC, so that its decisions are those of the CPU twin, not a
//! nearest-point policy's.

use wgpu::util::DeviceExt;

use crate::config::{self, DpOptions};
use crate::cycle::Cycle;
use crate::ecms::{Accum, State};
use crate::error::{Error, Result};
use crate::gpu::device::{DpPipelines, Gpu, Scopes};
use crate::gpu::run::{batched, entry, BatchOut, ChunkInfo, Fold, Shared};
use crate::gpu::sizing::{self, BatchNeeds};
use crate::gpu::{OnFailure, RunOutput, RunStats};
use crate::layout::{self, GpuAccum, GpuChunk, GpuDpGrid, GpuStep};
use crate::model::Powertrain;
use crate::params::Params;
use crate::run::RunEnd;

/// Backward steps per submission (each waits for the one before it, so a hung device is caught
/// within `wait_timeout_s` of a submission, not of the whole pass).
const STEPS_PER_SUBMIT: usize = 32;

/// Entries (8 bytes each) of one variant's tables: (J, psi) in f32 for `stride` entries a step,
/// steps 0..=K, then its `points` SoCs.
fn table_entries(n_steps: usize, stride: usize, points: usize) -> usize {
    (n_steps + 1) * stride + points
}

/// The bytes of one variant's tables (MODEL.md "DP on the GPU"): 8 ((K + 1) layers + 1) points.
pub fn table_bytes(n_steps: usize, opts: &DpOptions, layers: usize) -> u64 {
    let n = opts.soc_points.max(3);
    8 * table_entries(n_steps, layers * n, n) as u64
}

/// What one DP variant needs on the device: its tables, grid, parameters, state, partial sums
/// and (with `record`) decisions bound; each forward chunk's partial sums copied apart and read
/// back with its state and decisions; one invocation per (layer, point) in the backward pass; its
/// tables' entries in the u32 index. The uniform slots (one per step and chunk) are fixed.
pub(crate) fn dp_needs(
    n_steps: usize,
    opts: &DpOptions,
    layers: usize,
    record: bool,
    chunks: usize,
) -> BatchNeeds {
    let tables = table_bytes(n_steps, opts, layers);
    let grid = std::mem::size_of::<GpuDpGrid>() as u64;
    let mut e = crate::gpu::run::batch_needs(n_steps, record);
    let acc = std::mem::size_of::<GpuAccum>() as u64;
    let partial = chunks.max(1) as u64 * acc;
    e.bound.extend([tables, grid]);
    e.copied.push(partial);
    e.per_variant += tables + grid + 2 * partial;
    e.fixed = ((n_steps + chunks) * 256) as u64;
    e.invocations = (layers * opts.soc_points.max(3)) as u64;
    e.index_units = tables / 8;
    e
}

/// The most engine layers of a batch's variants (its tables are that many layers wide).
fn max_layers(variants: &[Params]) -> usize {
    variants.iter().map(config::layers).max().unwrap_or(1)
}

impl Gpu {
    /// Variants per DP batch (`sizing::plan` of [`dp_needs`]): its tables, like every buffer the
    /// kernels bind, within one storage binding, the backward pass's grid, the u32 indices of the
    /// tables and the memory budget. An error when one variant's tables alone do not fit.
    pub fn dp_batch_size(
        &self,
        n_variants: usize,
        n_steps: usize,
        opts: &DpOptions,
        layers: usize,
        record: bool,
    ) -> Result<usize> {
        let l = &self.limits;
        let bind = l.max_storage_buffer_binding_size.min(l.max_buffer_size);
        let per = table_bytes(n_steps, opts, layers);
        if per > bind {
            return Err(Error::Device(format!(
                "the DP tables of one variant ({n_steps} steps x {layers} engine layer(s) x {} \
                 SoC points: {} MiB) exceed the adapter's largest storage binding ({} MiB): use \
                 fewer --soc-points, a shorter cycle or --backend cpu",
                opts.soc_points,
                per >> 20,
                bind >> 20
            )));
        }
        let chunks = n_steps.div_ceil(self.forward_chunk());
        let plan = sizing::plan(
            n_variants,
            &self.batch_limits(),
            &dp_needs(n_steps, opts, layers, record, chunks),
        );
        Ok(plan.size)
    }

    fn forward_chunk(&self) -> usize {
        self.config
            .chunk_steps
            .filter(|k| *k > 0)
            .unwrap_or(self.config.max_chunk_steps)
            .max(1) as usize
    }

    /// Every variant over one cycle under DP, charge-sustaining (SoC_end >= SoC_initial): the twin
    /// of `dp::run_batch` (`record`: each step's decision too, as `dp::solve_variant` returns
    /// them). Failures as for [`Gpu::run`] (the simulator's rerun of a failed batch is the CPU DP).
    pub fn run_dp(
        &self,
        pt: &Powertrain,
        variants: &[Params],
        cycle: &Cycle,
        opts: &DpOptions,
        record: bool,
        on_failure: OnFailure,
    ) -> Result<RunOutput> {
        let steps = cycle.step_inputs();
        let n_steps = steps.len();
        let mut stats = RunStats::default();
        let c0 = self.counters();
        if variants.is_empty() || n_steps == 0 {
            let ends = variants
                .iter()
                .map(|p| RunEnd {
                    acc: Accum::default(),
                    state: State::initial(p),
                })
                .collect();
            return Ok(RunOutput {
                ends,
                decisions: record.then(Vec::new),
                stats,
            });
        }
        let layers = max_layers(variants);
        let stride = layers * opts.soc_points.max(3);
        let gsteps = layout::pack_steps(&steps);
        let setup = self
            .dp_batch_size(variants.len(), n_steps, opts, layers, record)
            .and_then(|b| Ok((b, self.dp_pipelines()?, self.upload_shared(pt, &gsteps)?)));
        let (batch, pipes, shared) = match setup {
            Ok(s) => s,
            Err(e) => match on_failure {
                OnFailure::Rerun(rerun) => {
                    stats.rerun(&e, 0..variants.len());
                    stats.cpu_fallback_batches += 1;
                    let (ends, decisions) = rerun(variants);
                    return Ok(RunOutput {
                        ends,
                        decisions: record.then_some(decisions),
                        stats,
                    });
                }
                OnFailure::Error => return Err(e),
            },
        };
        stats.batch_size = batch;
        let (ends, decisions) = batched(
            variants,
            batch,
            record,
            on_failure,
            &mut stats,
            |_, vars, stats| {
                self.run_dp_batch(
                    pipes, &shared, vars, &gsteps, cycle, opts, stride, record, stats,
                )
            },
            true,
        )?;
        stats.host_wait_s = self.counters().since(&c0).host_wait_s;
        Ok(RunOutput {
            ends,
            decisions,
            stats,
        })
    }

    #[allow(clippy::too_many_arguments)]
    fn run_dp_batch(
        &self,
        pipes: &DpPipelines,
        sh: &Shared,
        vars: &[Params],
        gsteps: &[GpuStep],
        cycle: &Cycle,
        opts: &DpOptions,
        stride: usize,
        record: bool,
        stats: &mut RunStats,
    ) -> Result<BatchOut> {
        self.check_alive("before the DP batch")?;
        self.note_batch();
        let b = self.dp_batch(pipes, sh, vars, gsteps.len(), cycle, opts, stride, record)?;
        self.dp_backward(pipes, &b, stride, stats)?;
        let bytes = self.dp_forward(pipes, &b, record, stats)?;
        self.dp_read_back(&b, vars, cycle, bytes)
    }

    /// The buffers and bind groups of one DP batch: the value tables with their terminal slices,
    /// the grids, the variants' buffers, one uniform slot per backward step and forward chunk.
    #[allow(clippy::too_many_arguments)]
    fn dp_batch(
        &self,
        pipes: &DpPipelines,
        sh: &Shared,
        vars: &[Params],
        k_steps: usize,
        cycle: &Cycle,
        opts: &DpOptions,
        stride: usize,
        record: bool,
    ) -> Result<DpBatch> {
        let d = &self.device;
        let n = vars.len();
        let scopes = Scopes::push(d);
        let (tables, grid_buf) = self.dp_tables(vars, k_steps, opts, stride);
        let (params_buf, state_buf, accum_buf) = self.variant_buffers(vars, cycle.distance_m());
        let dec_buf = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("decisions"),
            size: if record { (n * k_steps * 4) as u64 } else { 16 },
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let (chunks, align, slots) = self.dp_chunk_slots(n, k_steps, record);
        let chunk_buf = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dp chunks"),
            contents: &slots,
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let chunk_entry = wgpu::BindGroupEntry {
            binding: 6,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &chunk_buf,
                offset: 0,
                size: wgpu::BufferSize::new(std::mem::size_of::<GpuChunk>() as u64),
            }),
        };
        let bind_backward = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("dp_backward"),
            layout: &pipes.backward_layout,
            entries: &[
                entry(0, &sh.tables),
                entry(1, &sh.header),
                entry(2, &sh.steps),
                entry(3, &params_buf),
                chunk_entry.clone(),
                entry(8, &grid_buf),
                entry(10, &tables),
            ],
        });
        let bind_forward = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("dp_forward"),
            layout: &pipes.forward_layout,
            entries: &[
                entry(0, &sh.tables),
                entry(1, &sh.header),
                entry(2, &sh.steps),
                entry(3, &params_buf),
                entry(4, &state_buf),
                entry(5, &accum_buf),
                chunk_entry,
                entry(7, &dec_buf),
                entry(8, &grid_buf),
                entry(10, &tables),
            ],
        });
        let acc_bytes = (n * std::mem::size_of::<GpuAccum>()) as u64;
        let partial = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dp partial sums"),
            size: chunks.len() as u64 * acc_bytes,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        scopes.check("creating the DP batch's buffers")?;
        Ok(DpBatch {
            n,
            k_steps,
            align,
            chunks,
            state_buf,
            accum_buf,
            dec_buf,
            partial,
            bind_backward,
            bind_forward,
            _tables: tables,
            _grid: grid_buf,
            _params: params_buf,
            _chunks: chunk_buf,
        })
    }

    /// The value tables of a batch, each variant's terminal slice written (J_N = 0,
    /// psi_N = target - x, D.3, then the point SoCs in fixed point), and the grids' buffer.
    fn dp_tables(
        &self,
        vars: &[Params],
        k_steps: usize,
        opts: &DpOptions,
        stride: usize,
    ) -> (wgpu::Buffer, wgpu::Buffer) {
        let d = &self.device;
        let n = vars.len();
        let points = opts.soc_points.max(3);
        let per = table_entries(k_steps, stride, points);
        let mut grids = Vec::with_capacity(n);
        let tables = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dp tables"),
            size: (n * per * 8) as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        for (v, p) in vars.iter().enumerate() {
            let target = opts.target(p);
            let g = config::grid(p, opts, target);
            let terminal = v * per + k_steps * stride;
            grids.push(GpuDpGrid::new(
                &g,
                config::layers(p),
                stride,
                (v * per) as u32,
                (terminal + stride) as u32,
            ));
            let xs: Vec<f64> = (0..g.n).map(|i| g.x(i)).collect();
            let mut tail: Vec<[u32; 2]> = (0..stride)
                .map(|e| [0f32.to_bits(), ((target - xs[e % g.n]) as f32).to_bits()])
                .collect();
            tail.extend(xs.iter().map(|&x| {
                let (hi, lo) = layout::soc_to_fixed(x);
                [hi as u32, lo]
            }));
            self.queue
                .write_buffer(&tables, (terminal * 8) as u64, bytemuck::cast_slice(&tail));
        }
        let grid_buf = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("dp grid"),
            contents: bytemuck::cast_slice(&grids),
            usage: wgpu::BufferUsages::STORAGE,
        });
        (tables, grid_buf)
    }

    /// The forward chunks of a batch and its uniform slots: one per backward step, then one per
    /// forward chunk, each at the adapter's uniform offset alignment.
    fn dp_chunk_slots(
        &self,
        n: usize,
        k_steps: usize,
        record: bool,
    ) -> (Vec<ChunkInfo>, usize, Vec<u8>) {
        let chunk_len = self.forward_chunk();
        let chunks: Vec<ChunkInfo> = (0..k_steps)
            .step_by(chunk_len)
            .map(|begin| ChunkInfo {
                begin,
                count: chunk_len.min(k_steps - begin),
            })
            .collect();
        let align = (self.limits.min_uniform_buffer_offset_alignment as usize)
            .max(std::mem::size_of::<GpuChunk>());
        let mut slots = vec![0u8; (k_steps + chunks.len()) * align];
        let mut put = |slot: usize, c: GpuChunk| {
            slots[slot * align..slot * align + std::mem::size_of::<GpuChunk>()]
                .copy_from_slice(bytemuck::bytes_of(&c));
        };
        for k in 0..k_steps {
            put(
                k,
                GpuChunk {
                    step_begin: k as u32,
                    step_count: 1,
                    n_variants: n as u32,
                    ..Default::default()
                },
            );
        }
        for (c, ch) in chunks.iter().enumerate() {
            put(
                k_steps + c,
                GpuChunk {
                    step_begin: ch.begin as u32,
                    step_count: ch.count as u32,
                    n_variants: n as u32,
                    record: record as u32,
                    record_stride: k_steps as u32,
                    ..Default::default()
                },
            );
        }
        (chunks, align, slots)
    }

    /// The backward pass (D.2, D.3), step K - 1 down to 0: a pass per step, since step k reads
    /// what step k + 1 wrote.
    fn dp_backward(
        &self,
        pipes: &DpPipelines,
        b: &DpBatch,
        stride: usize,
        stats: &mut RunStats,
    ) -> Result<()> {
        let d = &self.device;
        // A variant's (layer, point) invocations padded to whole workgroups: one workgroup holds
        // one variant's points, which share the step's candidates' drives (shaders/dp_step.wgsl).
        let wg = self.config.workgroup_size as usize;
        let grid_b = self.grid(b.n * stride.div_ceil(wg) * wg);
        stats.grid = (stats.grid.0.max(grid_b.0), stats.grid.1.max(grid_b.1));
        let order: Vec<usize> = (0..b.k_steps).rev().collect();
        let mut in_flight: Option<wgpu::SubmissionIndex> = None;
        for group in order.chunks(STEPS_PER_SUBMIT) {
            let what = format!(
                "DP backward pass, steps {}..={}",
                group[group.len() - 1],
                group[0]
            );
            let scopes = Scopes::push(d);
            let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dp backward"),
            });
            for &k in group {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("dp_backward"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipes.backward);
                pass.set_bind_group(0, &b.bind_backward, &[(k * b.align) as u32]);
                pass.dispatch_workgroups(grid_b.0, grid_b.1, 1);
            }
            let index = self.submit(enc.finish());
            scopes.check(&what)?;
            self.check_alive(&what)?;
            stats.dispatches += group.len();
            self.note_dispatches(group.len(), b.n);
            if let Some(prev) = in_flight.replace(index) {
                self.wait(Some(prev), &what)?;
            }
        }
        Ok(())
    }

    /// The forward pass (D.4), chunk by chunk, each chunk's partial sums copied apart, and in the
    /// same submission the read-back of the partial sums, the final state and (with `record`)
    /// the decisions: one wait for the pass and its results. Returns those bytes in that order.
    fn dp_forward(
        &self,
        pipes: &DpPipelines,
        b: &DpBatch,
        record: bool,
        stats: &mut RunStats,
    ) -> Result<Vec<Vec<u8>>> {
        let d = &self.device;
        let grid_f = self.grid(b.n);
        let acc_bytes = (b.n * std::mem::size_of::<GpuAccum>()) as u64;
        let scopes = Scopes::push(d);
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("dp forward"),
        });
        for (c, ch) in b.chunks.iter().enumerate() {
            {
                let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                    label: Some("dp_forward"),
                    timestamp_writes: None,
                });
                pass.set_pipeline(&pipes.forward);
                pass.set_bind_group(0, &b.bind_forward, &[((b.k_steps + c) * b.align) as u32]);
                pass.dispatch_workgroups(grid_f.0, grid_f.1, 1);
            }
            enc.copy_buffer_to_buffer(&b.accum_buf, 0, &b.partial, c as u64 * acc_bytes, acc_bytes);
            stats.note_chunk(ch.count);
        }
        self.note_dispatches(b.chunks.len(), b.n);
        let mut srcs = vec![&b.partial, &b.state_buf];
        srcs.extend(record.then_some(&b.dec_buf));
        let rb = self.record_read_back(&mut enc, &srcs);
        let index = self.submit(enc.finish());
        rb.map();
        scopes.check("DP forward pass")?;
        self.finish_read_back(rb, index, "DP forward pass and its read-back")
    }

    /// A batch's results from the bytes [`Gpu::dp_forward`] read back: the chunks' partial sums
    /// folded into f64, the states and, when recorded, the decisions.
    fn dp_read_back(
        &self,
        b: &DpBatch,
        vars: &[Params],
        cycle: &Cycle,
        bytes: Vec<Vec<u8>>,
    ) -> Result<BatchOut> {
        let n = b.n;
        let all: Vec<GpuAccum> = bytemuck::pod_collect_to_vec(&bytes[0]);
        let states = bytemuck::pod_collect_to_vec(&bytes[1]);
        let decisions = bytes
            .get(2)
            .map(|d| bytemuck::pod_collect_to_vec(d))
            .unwrap_or_default();
        let mut fold = Fold::new(vars);
        for (c, ch) in b.chunks.iter().enumerate() {
            fold.add(&all[c * n..(c + 1) * n], ch)?;
        }
        // The final distance as `ecms::apply` sums it (step by step, f64).
        let end_distance = cycle
            .step_inputs()
            .iter()
            .fold(0.0, |x, s| x + s.v_mps * s.dt_s);
        Ok(BatchOut {
            ends: fold.finish(&states, end_distance),
            decisions,
        })
    }
}

/// What `Gpu::dp_batch` sets up for one batch; the buffers only the bind groups use are kept
/// alive with them.
struct DpBatch {
    n: usize,
    k_steps: usize,
    /// Bytes between uniform slots.
    align: usize,
    chunks: Vec<ChunkInfo>,
    state_buf: wgpu::Buffer,
    accum_buf: wgpu::Buffer,
    dec_buf: wgpu::Buffer,
    partial: wgpu::Buffer,
    bind_backward: wgpu::BindGroup,
    bind_forward: wgpu::BindGroup,
    _tables: wgpu::Buffer,
    _grid: wgpu::Buffer,
    _params: wgpu::Buffer,
    _chunks: wgpu::Buffer,
}
