//! Multiply-add counts of the fast network's layers, for the benchmarks' rate tables.

use multigrasp_geometry::kernel_map::KernelMap;

use super::{FastBlock, FastNet};
use crate::backbone::StageMap;
use crate::config::{CROP_MLP_WIDTH, GROUP_XYZ_CHANNELS};
use crate::geometry::SparseGeometry;

impl FastBlock {
    fn macs(&self, sub: &KernelMap, rows: usize) -> u64 {
        self.conv1.macs(sub) + self.conv2.macs(sub) + self.downsample.as_ref().map_or(0, |d| (rows * d.cin * d.cout) as u64)
    }
}

impl FastNet {
    /// Multiply-adds per backbone stage on a geometry:
    /// `(stage name, MACs)` — stem, encoder 1..4, decoder 5..8, final.
    pub fn backbone_macs(&self, g: &SparseGeometry) -> Vec<(String, u64)> {
        let rows = |level: usize| g.level_sizes[level];
        self.plan
            .iter()
            .zip(&self.stages)
            .map(|(st, f)| {
                let conv = match st.conv.map {
                    StageMap::Stem => f.conv.macs(&g.stem),
                    StageMap::Down(i) => f.conv.macs(&g.down[i]),
                    StageMap::Up(l) => f.conv.macs(&g.up[l]),
                    StageMap::Pointwise => (rows(st.level) * f.conv.cin * f.conv.cout) as u64,
                };
                let block = f.block.as_ref().map_or(0, |b| b.macs(&g.sub[st.level], rows(st.level)));
                (st.name.clone(), conv + block)
            })
            .collect()
    }

    /// Multiply-adds of the refiner for `seeds` seeds.
    pub fn refiner_macs(&self, seeds: usize) -> u64 {
        let per_seed = self.rotation1.cin * self.rotation1.cout
            + self.rotation2.cin * self.rotation2.cout
            + self.crop0_feat.cin * self.crop0_feat.cout
            + self.num_samples * (GROUP_XYZ_CHANNELS * CROP_MLP_WIDTH + self.crop1.cin * self.crop1.cout)
            + self.swad1.cin * self.swad1.cout
            + self.swad2.cin * self.swad2.cout;
        (seeds * per_seed) as u64
    }
}
