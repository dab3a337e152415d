//! Writing a run's scenes: each scan's coarse and completed scene, and the drive's map.

use mcap::records::MessageHeader;

use crate::cloud::Cloud;
use crate::error::{Error, Result};
use crate::mcap_io::DecodedCloud;
use crate::model::Completion;

use super::record::MapWritten;
use super::{HEIGHT, LIDAR_FRAME, Run};

impl Run<'_> {
    /// Writes a scan's coarse scene (when refined) and its completed scene in the scan's frame
    /// and stamp, sequence numbered by the scan's index so that shards merge into the messages
    /// of one run. Returns the completed scene, which the map takes.
    pub(super) fn write_scenes(
        &mut self,
        this: usize,
        header: &MessageHeader,
        scan: &DecodedCloud,
        completion: Completion,
    ) -> Result<Cloud> {
        let frame = if scan.frame_id.is_empty() {
            LIDAR_FRAME
        } else {
            &scan.frame_id
        };
        if let (Some(channel), Some(coarse)) = (self.coarse_channel, completion.coarse) {
            self.out.write_cloud(
                channel,
                this as u32,
                header.log_time,
                &Cloud::from_points(coarse),
                frame,
                scan.timestamp_nanos,
                HEIGHT,
            )?;
        }
        let completed = Cloud::from_points(completion.points);
        self.out.write_cloud(
            self.channel,
            this as u32,
            header.log_time,
            &completed,
            frame,
            scan.timestamp_nanos,
            HEIGHT,
        )?;
        Ok(completed)
    }

    /// Writes `/completion/map` when accumulating. The pairer is finished first: a scan still
    /// waiting for its pose is an error, and its count of dropped points is only final then.
    pub(super) fn write_map(&mut self) -> Result<Option<MapWritten>> {
        let (Some(acc), Some(options)) = (self.accumulating.take(), &self.options.accumulate)
        else {
            return Ok(None);
        };
        acc.pairer.finish()?;
        self.tally.dropped += acc.pairer.dropped_non_finite();
        let (map, stamp, world) = acc
            .drive
            .finish(options)
            .ok_or_else(|| Error::invalid("--accumulate: no scan was completed"))?;
        for (i, cloud) in map
            .clouds(options.max_points_per_message, false)
            .enumerate()
        {
            self.out
                .write_cloud(acc.channel, i as u32, stamp, &cloud, &world, stamp, HEIGHT)?;
        }
        Ok(Some(MapWritten {
            world_frame: world,
            voxel_size: options.config.voxel_size,
            points: map.len(),
        }))
    }
}
