//! Adapter choice, the device and its compute pipeline, and the failure detectors: device-lost
//! callback, uncaptured-error handler, error scopes around every group of calls.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crate::error::{Error, Result};
use crate::gpu::shader;
use crate::gpu::GpuConfig;

/// What an adapter is, in the words `hevsweep devices` prints.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub device_type: wgpu::DeviceType,
    pub backend: wgpu::Backend,
    pub driver: String,
    pub driver_info: String,
}

impl AdapterSummary {
    fn of(info: &wgpu::AdapterInfo) -> AdapterSummary {
        AdapterSummary {
            name: info.name.clone(),
            device_type: info.device_type,
            backend: info.backend,
            driver: info.driver.clone(),
            driver_info: info.driver_info.clone(),
        }
    }

    /// A hardware GPU: discrete or integrated (what `--backend auto` takes).
    pub fn is_hardware(&self) -> bool {
        is_hardware(self.device_type)
    }

    /// "name (device type X, API Y)".
    pub fn describe(&self) -> String {
        format!(
            "{} (device type {:?}, API {:?})",
            self.name, self.device_type, self.backend
        )
    }
}

fn is_hardware(t: wgpu::DeviceType) -> bool {
    matches!(
        t,
        wgpu::DeviceType::DiscreteGpu | wgpu::DeviceType::IntegratedGpu
    )
}

/// Which adapters a request accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Want {
    /// Discrete or integrated GPUs only (`--backend auto`).
    Hardware,
    /// Any adapter, software ones (lavapipe "llvmpipe", device type Cpu) included (`--backend gpu`).
    Any,
}

fn instance() -> wgpu::Instance {
    wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env())
}

/// Every adapter wgpu finds (all backends the build and the environment allow; `WGPU_BACKEND`
/// narrows them).
pub fn list_adapters() -> Vec<AdapterSummary> {
    let inst = instance();
    pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| AdapterSummary::of(&a.get_info()))
        .collect()
}

/// Preference order: device type first (discrete, integrated, virtual, software, other), then the
/// API (Vulkan, Metal, DX12, GL).
fn rank(info: &wgpu::AdapterInfo) -> (u8, u8) {
    let t = match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    };
    let b = match info.backend {
        wgpu::Backend::Vulkan => 0,
        wgpu::Backend::Metal => 1,
        wgpu::Backend::Dx12 => 2,
        wgpu::Backend::Gl => 3,
        _ => 4,
    };
    (t, b)
}

/// The two passes' pipelines and bind group layouts.
pub(crate) struct DpPipelines {
    pub(crate) backward: wgpu::ComputePipeline,
    pub(crate) forward: wgpu::ComputePipeline,
    pub(crate) backward_layout: wgpu::BindGroupLayout,
    pub(crate) forward_layout: wgpu::BindGroupLayout,
}

/// An open device with the step pipeline, ready to run batches.
pub struct Gpu {
    pub adapter: AdapterSummary,
    pub(crate) config: GpuConfig,
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) pipeline: wgpu::ComputePipeline,
    pub(crate) bind_layout: wgpu::BindGroupLayout,
    pub(crate) limits: wgpu::Limits,
    /// The DP kernel's pipelines, built on the first DP run.
    pub(crate) dp: std::sync::OnceLock<DpPipelines>,
    lost: Arc<Mutex<Option<String>>>,
    uncaptured: Arc<Mutex<Vec<String>>>,
    counters: Counters,
}

/// Running totals of a device's work (`Gpu::counters`).
#[derive(Default)]
struct Counters {
    batches: AtomicU64,
    dispatches: AtomicU64,
    /// Variants summed over dispatches.
    variant_dispatches: AtomicU64,
    /// Nanoseconds the host spent blocked on the device (`Gpu::submit`, `Gpu::wait`).
    wait_ns: AtomicU64,
}

/// What a device did, all runs together since it opened: batches, dispatches (each covering
/// a batch's variants), and the time the host spent blocked on the device: in polls that wait
/// for a submission (where map read-backs complete) and in the submissions themselves (a driver
/// may block there: lavapipe runs the work inside `queue.submit`). The difference of two
/// snapshots ([`DeviceCounters::since`]) is what the runs between them did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DeviceCounters {
    pub batches: u64,
    pub dispatches: u64,
    pub variant_dispatches: u64,
    pub host_wait_s: f64,
}

impl DeviceCounters {
    /// What was done between `earlier` and this snapshot.
    pub fn since(&self, earlier: &DeviceCounters) -> DeviceCounters {
        DeviceCounters {
            batches: self.batches - earlier.batches,
            dispatches: self.dispatches - earlier.dispatches,
            variant_dispatches: self.variant_dispatches - earlier.variant_dispatches,
            host_wait_s: self.host_wait_s - earlier.host_wait_s,
        }
    }

    /// Mean variants per dispatch (0 without dispatches).
    pub fn variants_per_dispatch(&self) -> f64 {
        if self.dispatches == 0 {
            0.0
        } else {
            self.variant_dispatches as f64 / self.dispatches as f64
        }
    }
}

impl Gpu {
    /// Opens the best adapter `want` accepts. `HEVSWEEP_ADAPTER=text` restricts the choice to
    /// adapters whose name contains `text` (case-insensitive). `Ok(None)`: no adapter qualifies.
    pub fn open(want: Want, config: GpuConfig) -> Result<Option<Gpu>> {
        let inst = instance();
        let filter = std::env::var("HEVSWEEP_ADAPTER")
            .ok()
            .filter(|s| !s.is_empty())
            .map(|s| s.to_lowercase());
        let mut adapters: Vec<wgpu::Adapter> =
            pollster::block_on(inst.enumerate_adapters(wgpu::Backends::all()))
                .into_iter()
                .filter(|a| want == Want::Any || is_hardware(a.get_info().device_type))
                .filter(|a| match &filter {
                    Some(f) => a.get_info().name.to_lowercase().contains(f),
                    None => true,
                })
                .collect();
        adapters.sort_by_key(|a| rank(&a.get_info()));
        let Some(adapter) = adapters.into_iter().next() else {
            return Ok(None);
        };
        Gpu::with_adapter(adapter, config).map(Some)
    }

    /// Like `open(Want::Any)`, but no adapter is an error saying so.
    pub fn open_any(config: GpuConfig) -> Result<Gpu> {
        Gpu::open(Want::Any, config)?.ok_or_else(|| {
            let mut msg = String::from(
                "no GPU adapter found (not even a software one such as lavapipe); \
                 install a Vulkan driver (e.g. mesa-vulkan-drivers) or use --backend cpu",
            );
            if std::env::var("HEVSWEEP_ADAPTER").is_ok_and(|s| !s.is_empty()) {
                msg.push_str(" (HEVSWEEP_ADAPTER restricts the choice)");
            }
            Error::Device(msg)
        })
    }

    fn with_adapter(adapter: wgpu::Adapter, config: GpuConfig) -> Result<Gpu> {
        if config.workgroup_size == 0 {
            return Err(Error::Usage("workgroup size must be at least 1".into()));
        }
        let info = adapter.get_info();
        let summary = AdapterSummary::of(&info);
        // The adapter's real limits, not the defaults: batches are sized from them.
        let limits = adapter.limits();
        if config.workgroup_size > limits.max_compute_workgroup_size_x
            || config.workgroup_size > limits.max_compute_invocations_per_workgroup
        {
            return Err(Error::Device(format!(
                "{}: workgroup size {} exceeds the adapter's limit {}",
                summary.describe(),
                config.workgroup_size,
                limits
                    .max_compute_workgroup_size_x
                    .min(limits.max_compute_invocations_per_workgroup)
            )));
        }
        let desc = wgpu::DeviceDescriptor {
            label: Some("hevsweep"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            Error::Device(format!(
                "{}: cannot open the device: {e}",
                summary.describe()
            ))
        })?;

        let lost: Arc<Mutex<Option<String>>> = Arc::new(Mutex::new(None));
        let lost_cb = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut l) = lost_cb.lock() {
                *l = Some(format!("device lost ({reason:?}): {msg}"));
            }
        });
        let uncaptured: Arc<Mutex<Vec<String>>> = Arc::new(Mutex::new(Vec::new()));
        let unc_cb = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut u) = unc_cb.lock() {
                u.push(e.to_string());
            }
        }));

        let scopes = Scopes::push(&device);
        let source = shader::assemble(shader::ECMS_STEP).map_err(Error::Device)?;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(shader::ECMS_STEP),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let bind_layout = bind_group_layout(&device, "ecms_step", &[]).map_err(Error::Device)?;
        let pipeline = compute_pipeline_with(
            &device,
            &module,
            &bind_layout,
            "ecms_step",
            &[
                ("WORKGROUP_SIZE", config.workgroup_size as f64),
                ("SEARCH_CUTS", config.search_cuts as u32 as f64),
            ],
        );
        scopes.check("building the step pipeline")?;
        let gpu = Gpu {
            adapter: summary,
            config,
            device,
            queue,
            pipeline,
            bind_layout,
            limits,
            dp: std::sync::OnceLock::new(),
            lost,
            uncaptured,
            counters: Counters::default(),
        };
        gpu.check_alive("building the step pipeline")?;
        Ok(gpu)
    }

    /// The DP kernel's pipelines (shaders/dp_step.wgsl), built on the first DP run with the
    /// device's workgroup size.
    pub(crate) fn dp_pipelines(&self) -> Result<&DpPipelines> {
        if let Some(p) = self.dp.get() {
            return Ok(p);
        }
        let d = &self.device;
        let scopes = Scopes::push(d);
        let source = shader::assemble(shader::DP_STEP).map_err(Error::Device)?;
        let module = d.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(shader::DP_STEP),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        // Both passes bind `chunk` at an offset: one slot per step (backward), per chunk (forward).
        let backward_layout =
            bind_group_layout(d, "dp_backward", &["chunk"]).map_err(Error::Device)?;
        let forward_layout =
            bind_group_layout(d, "dp_forward", &["chunk"]).map_err(Error::Device)?;
        let wg = self.config.workgroup_size;
        let constants = [
            ("WORKGROUP_SIZE", wg as f64),
            ("SEARCH_CUTS", self.config.search_cuts as u32 as f64),
        ];
        let backward =
            compute_pipeline_with(d, &module, &backward_layout, "dp_backward", &constants);
        let forward = compute_pipeline(d, &module, &forward_layout, "dp_forward", wg);
        scopes.check("building the DP pipelines")?;
        self.check_alive("building the DP pipelines")?;
        let _ = self.dp.set(DpPipelines {
            backward,
            forward,
            backward_layout,
            forward_layout,
        });
        Ok(self.dp.get().expect("just set"))
    }

    /// The knobs the device was opened with. They are fixed at opening: the workgroup size is
    /// compiled into the pipelines, so a changed one would dispatch too few workgroups.
    ///
    /// ```compile_fail
    /// # fn f(mut g: hevsweep::gpu::Gpu) {
    /// g.config.workgroup_size = 128; // private: open another device instead
    /// # }
    /// ```
    pub fn config(&self) -> &GpuConfig {
        &self.config
    }

    /// The device's limits (those of the adapter).
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// An error when the device was lost or an error escaped every scope.
    pub(crate) fn check_alive(&self, what: &str) -> Result<()> {
        if let Some(l) = self.lost.lock().ok().and_then(|l| l.clone()) {
            return Err(Error::Device(format!("{what}: {l}")));
        }
        if let Ok(mut u) = self.uncaptured.lock() {
            if !u.is_empty() {
                let msg = u.join("; ");
                u.clear();
                return Err(Error::Device(format!("{what}: {msg}")));
            }
        }
        Ok(())
    }

    /// What the device did since it opened ([`DeviceCounters`]).
    pub fn counters(&self) -> DeviceCounters {
        let c = &self.counters;
        DeviceCounters {
            batches: c.batches.load(Ordering::Relaxed),
            dispatches: c.dispatches.load(Ordering::Relaxed),
            variant_dispatches: c.variant_dispatches.load(Ordering::Relaxed),
            host_wait_s: c.wait_ns.load(Ordering::Relaxed) as f64 * 1e-9,
        }
    }

    /// Counts `dispatches` dispatches of `variants` variants each.
    pub(crate) fn note_dispatches(&self, dispatches: usize, variants: usize) {
        let c = &self.counters;
        c.dispatches.fetch_add(dispatches as u64, Ordering::Relaxed);
        c.variant_dispatches
            .fetch_add((dispatches * variants) as u64, Ordering::Relaxed);
    }

    /// Counts one batch.
    pub(crate) fn note_batch(&self) {
        self.counters.batches.fetch_add(1, Ordering::Relaxed);
    }

    /// Submits `cmds`, the time the call takes counted as host wait: a driver may block in it
    /// (a full queue; lavapipe runs the work inside the call).
    pub(crate) fn submit(&self, cmds: wgpu::CommandBuffer) -> wgpu::SubmissionIndex {
        let t0 = std::time::Instant::now();
        let index = self.queue.submit([cmds]);
        self.counters
            .wait_ns
            .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        index
    }

    /// Waits for a submission (at most `config.wait_timeout_s`), the time blocked counted as host
    /// wait; a timeout, a poll error or a lost device is an error naming `what`.
    pub(crate) fn wait(&self, index: Option<wgpu::SubmissionIndex>, what: &str) -> Result<()> {
        let timeout = std::time::Duration::from_secs_f64(self.config.wait_timeout_s);
        let t0 = std::time::Instant::now();
        let r = self.device.poll(wgpu::PollType::Wait {
            submission_index: index,
            timeout: Some(timeout),
        });
        self.counters
            .wait_ns
            .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
        if let Err(e) = r {
            return Err(Error::Device(format!(
                "{what}: waiting for the GPU failed: {e}"
            )));
        }
        self.check_alive(what)
    }

    /// Test hook: destroys the device, as a driver reset would.
    pub(crate) fn destroy_device(&self) {
        self.device.destroy();
    }
}

/// The layout entries of entry point `entry`'s bind group: the bindings build.rs reflected from
/// its WGSL (`shader::BINDINGS`), every one visible to compute. `dynamic` names the uniforms the
/// host binds at an offset per dispatch (`has_dynamic_offset`, which the shader cannot say); the
/// error names an entry without reflected bindings, or a `dynamic` name that the entry does not
/// use as a uniform.
pub(crate) fn layout_entries(
    entry: &str,
    dynamic: &[&str],
) -> std::result::Result<Vec<wgpu::BindGroupLayoutEntry>, String> {
    let bindings = shader::bindings(entry)
        .ok_or_else(|| format!("{entry}: no such entry point among the kernels"))?;
    for name in dynamic {
        if !bindings
            .iter()
            .any(|b| b.name == *name && b.kind == shader::BindingKind::Uniform)
        {
            return Err(format!(
                "{entry}: '{name}' is bound at a dynamic offset but is no uniform the entry uses"
            ));
        }
    }
    Ok(bindings
        .iter()
        .map(|b| wgpu::BindGroupLayoutEntry {
            binding: b.binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty: match b.kind {
                    shader::BindingKind::Uniform => wgpu::BufferBindingType::Uniform,
                    shader::BindingKind::Storage { read_only } => {
                        wgpu::BufferBindingType::Storage { read_only }
                    }
                },
                has_dynamic_offset: dynamic.contains(&b.name),
                min_binding_size: None,
            },
            count: None,
        })
        .collect())
}

/// The bind group layout of entry point `entry` (`layout_entries`).
pub(crate) fn bind_group_layout(
    device: &wgpu::Device,
    entry: &str,
    dynamic: &[&str],
) -> std::result::Result<wgpu::BindGroupLayout, String> {
    let entries = layout_entries(entry, dynamic)?;
    Ok(
        device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(entry),
            entries: &entries,
        }),
    )
}

/// The pipeline of entry point `entry` of `module` over one bind group, `WORKGROUP_SIZE` set.
pub(crate) fn compute_pipeline(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::BindGroupLayout,
    entry: &str,
    workgroup_size: u32,
) -> wgpu::ComputePipeline {
    compute_pipeline_with(
        device,
        module,
        layout,
        entry,
        &[("WORKGROUP_SIZE", workgroup_size as f64)],
    )
}

/// `compute_pipeline` with the pipeline-overridable constants given.
pub(crate) fn compute_pipeline_with(
    device: &wgpu::Device,
    module: &wgpu::ShaderModule,
    layout: &wgpu::BindGroupLayout,
    entry: &str,
    constants: &[(&str, f64)],
) -> wgpu::ComputePipeline {
    let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
        label: Some(entry),
        bind_group_layouts: &[Some(layout)],
        immediate_size: 0,
    });
    device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: Some(entry),
        layout: Some(&pipeline_layout),
        module,
        entry_point: Some(entry),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants,
            ..Default::default()
        },
        cache: None,
    })
}

/// Out-of-memory, validation and internal error scopes, pushed together, popped together.
pub(crate) struct Scopes {
    guards: Vec<wgpu::ErrorScopeGuard>,
}

impl Scopes {
    pub(crate) fn push(device: &wgpu::Device) -> Scopes {
        Scopes {
            guards: vec![
                device.push_error_scope(wgpu::ErrorFilter::OutOfMemory),
                device.push_error_scope(wgpu::ErrorFilter::Validation),
                device.push_error_scope(wgpu::ErrorFilter::Internal),
            ],
        }
    }

    /// Pops the scopes (innermost first); the first error caught, if any, naming `what`.
    pub(crate) fn check(mut self, what: &str) -> Result<()> {
        let mut errors = Vec::new();
        while let Some(g) = self.guards.pop() {
            if let Some(e) = pollster::block_on(g.pop()) {
                errors.push(e.to_string());
            }
        }
        if errors.is_empty() {
            Ok(())
        } else {
            Err(Error::Device(format!("{what}: {}", errors.join("; "))))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dynamic_of(e: &[wgpu::BindGroupLayoutEntry]) -> Vec<(u32, bool)> {
        e.iter()
            .map(|x| match x.ty {
                wgpu::BindingType::Buffer {
                    has_dynamic_offset, ..
                } => (x.binding, has_dynamic_offset),
                _ => unreachable!(),
            })
            .collect()
    }

    /// The DP passes bind `chunk` at an offset per dispatch: its entry, and only it, is dynamic;
    /// a dynamic name the shader does not use as a uniform is an error.
    #[test]
    fn dynamic_offsets_only_where_named_and_only_on_uniforms() {
        let chunk = shader::bindings("dp_forward")
            .unwrap()
            .iter()
            .find(|b| b.name == "chunk")
            .unwrap()
            .binding;
        for entry in ["dp_backward", "dp_forward"] {
            let e = layout_entries(entry, &["chunk"]).unwrap();
            for (binding, dynamic) in dynamic_of(&e) {
                assert_eq!(dynamic, binding == chunk, "{entry}: binding {binding}");
            }
        }
        let e = layout_entries("ecms_step", &[]).unwrap();
        assert!(dynamic_of(&e).iter().all(|(_, d)| !d));
        for bad in ["tables", "no_such_variable"] {
            let msg = layout_entries("dp_forward", &[bad]).unwrap_err();
            assert!(msg.contains(bad) && msg.contains("no uniform"), "{msg}");
        }
        assert!(layout_entries("no_such_entry", &[]).is_err());
    }
}
