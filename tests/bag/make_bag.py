"""Writes a ROS 2 stereo bag with the Python `mcap` and `mcap-ros2-support`
writers, as the tests of `infer --bag` read it (tests/bag.rs).

    make_bag.py OUT.mcap LEFT.npy RIGHT.npy [options]

LEFT/RIGHT are (1, 3, H, W) float32 arrays of 8-bit values (the parity
fixtures). Frame i is stamped 1700000000 s + i * 100 ms; its camera_info
comes first, then the left image (log time stamp + 1 ms), then the right
(stamp + 2 ms). The faults are written through the plain MCAP writer under
the ROS 2 one.
"""

import argparse

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer
from mcap_ros2._dynamic import serialize_dynamic

SEP = "=" * 80
TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
DEPS = f"{SEP}\nMSG: std_msgs/Header\n{HEADER}{SEP}\nMSG: builtin_interfaces/Time\n{TIME}"
IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
         "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + DEPS)
COMPRESSED = "std_msgs/Header header\nstring format\nuint8[] data\n" + DEPS
ROI = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n"
CAMERA_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
               "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
               "uint32 binning_y\nsensor_msgs/RegionOfInterest roi\n"
               + DEPS + f"{SEP}\nMSG: sensor_msgs/RegionOfInterest\n{ROI}")
BASE = 1_700_000_000 * 10**9
FOCAL, BASELINE_M = 120.0, 0.1


def hwc(path):
    a = np.load(path)[0].transpose(1, 2, 0)
    return np.round(a).astype(np.uint8)


def image_msg(pixels, encoding, stamp, frame, pad):
    h, w, _ = pixels.shape
    if encoding == "bgr8":
        pixels = pixels[:, :, ::-1]
    elif encoding == "mono8":
        pixels = pixels[:, :, :1]
    elif encoding == "rgba8":
        pixels = np.concatenate([pixels, np.full((h, w, 1), 7, np.uint8)], axis=2)
    rows = pixels.reshape(h, -1)
    step = rows.shape[1] + pad
    data = np.zeros((h, step), np.uint8)
    data[:, :rows.shape[1]] = rows
    return {"header": header(stamp, frame), "height": h, "width": w, "encoding": encoding,
            "is_bigendian": 0, "step": step, "data": data.tobytes()}


def header(stamp, frame):
    return {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9}, "frame_id": frame}


def info_msg(h, w, stamp, frame, right, raw):
    tx = -FOCAL * BASELINE_M if right else 0.0
    k = [FOCAL, 0, w / 2, 0, FOCAL, h / 2, 0, 0, 1]
    return {"header": header(stamp, frame), "height": h, "width": w,
            "distortion_model": "plumb_bob", "d": [0.05 if raw else 0.0, 0, 0, 0, 0],
            "k": k, "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
            "p": [FOCAL, 0, w / 2, tx, 0, FOCAL, h / 2, 0, 0, 0, 1, 0],
            "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("left")
    p.add_argument("right")
    p.add_argument("--frames", type=int, default=3)
    p.add_argument("--tile", default="1x1", help="ROWSxCOLUMNS copies of the images (bench/bag: 5x4 is 480x640)")
    p.add_argument("--encoding", default="rgb8")
    p.add_argument("--right-encoding", default="bgr8")
    p.add_argument("--pad", type=int, default=4, help="bytes of padding after each row")
    p.add_argument("--compressed", action="store_true", help="right images as PNG CompressedImage")
    p.add_argument("--png-right", help="the PNG file the compressed right images hold")
    p.add_argument("--drop-right", type=int, action="append", default=[])
    p.add_argument("--info", choices=["rectified", "raw", "none"], default="rectified")
    p.add_argument("--skew-ns", type=int, default=0, help="right stamps later by this")
    p.add_argument("--chunk-size", type=int, default=1024 * 1024)
    p.add_argument("--compression", choices=["zstd", "none"], default="zstd")
    p.add_argument("--bad-schema-at", type=int, help="the right image of this frame on a channel whose schema does not parse")
    p.add_argument("--short-at", type=int, help="the left image of this frame cut short of its declared size")
    a = p.parse_args()
    rows, columns = map(int, a.tile.split("x"))
    left, right = (np.tile(hwc(side), (rows, columns, 1)) for side in (a.left, a.right))
    h, w, _ = left.shape
    compression = CompressionType.ZSTD if a.compression == "zstd" else CompressionType.NONE
    with open(a.out, "wb") as f:
        wr = Writer(f, chunk_size=a.chunk_size, compression=compression)
        image_schema = wr.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        info_schema = wr.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        compressed_schema = wr.register_msgdef("sensor_msgs/msg/CompressedImage", COMPRESSED)
        raw = wr._writer
        bad_channel = None
        for i in range(a.frames):
            stamp = BASE + i * 100_000_000
            if a.info != "none":
                for side, topic in (("left", "/stereo/left/camera_info"), ("right", "/stereo/right/camera_info")):
                    wr.write_message(topic, info_schema, info_msg(h, w, stamp, "cam_" + side, side == "right", a.info == "raw"),
                                     log_time=stamp, sequence=i)
            lmsg = image_msg(left, a.encoding, stamp, "cam_left", a.pad)
            if i == a.short_at:
                data = serialize_dynamic("sensor_msgs/msg/Image", IMAGE)["sensor_msgs/msg/Image"](lmsg)
                raw.add_message(wr._channel_ids["/stereo/left/image_raw"], stamp + 1_000_000, data[:-50],
                                stamp + 1_000_000, i)
            else:
                wr.write_message("/stereo/left/image_raw", image_schema, lmsg, log_time=stamp + 1_000_000, sequence=i)
            if i in a.drop_right:
                continue
            rstamp = stamp + a.skew_ns
            if a.compressed:
                png = open(a.png_right, "rb").read()
                rmsg = {"header": header(rstamp, "cam_right"), "format": "png", "data": png}
                wr.write_message("/stereo/right/image_raw", compressed_schema, rmsg, log_time=stamp + 2_000_000, sequence=i)
                continue
            rmsg = image_msg(right, a.right_encoding, rstamp, "cam_right", a.pad)
            if i == a.bad_schema_at:
                data = serialize_dynamic("sensor_msgs/msg/Image", IMAGE)["sensor_msgs/msg/Image"](rmsg)
                schema = raw.register_schema("sensor_msgs/msg/Image", "ros2msg", b"uint32[ height\nstd_msgs/Header header\n")
                bad_channel = raw.register_channel("/stereo/right/image_raw", "cdr", schema)
                raw.add_message(bad_channel, stamp + 2_000_000, data, stamp + 2_000_000, i)
            else:
                wr.write_message("/stereo/right/image_raw", image_schema, rmsg, log_time=stamp + 2_000_000, sequence=i)
        wr.finish()


if __name__ == "__main__":
    main()
