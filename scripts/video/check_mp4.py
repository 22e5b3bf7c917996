#!/usr/bin/env python3
"""Independent check of an MP4 written by wbwam-video, with PyAV (ffmpeg) instead of our decoder.

usage: check_mp4.py VIDEO.mp4 RAW.rgb WIDTH HEIGHT FPS

RAW.rgb holds the source frames the video was encoded from: N frames of HWC uint8 RGB, concatenated
(N * HEIGHT * WIDTH * 3 bytes). The script decodes every frame of the video and checks
  * the stream is h264 / yuv420p at WIDTH x HEIGHT with average rate FPS,
  * it decodes to exactly N frames and the container reports N frames,
  * frame i has frame.time (pts * time_base) within 1e-4 s of i / FPS,
and prints one line per frame, "frame <i> time <seconds> psnr <dB>" (RGB PSNR against RAW frame i),
then "ok frames <N>". Thresholds on PSNR are left to the caller.

Exit status: 0 all checks passed, 1 a check failed, 2 bad arguments, 3 PyAV or numpy not importable.
"""

import sys
from fractions import Fraction

try:
    import av
    import numpy as np
except ImportError as e:
    print(f"skip: {e}", file=sys.stderr)
    sys.exit(3)

TIME_TOLERANCE_S = 1e-4


def fail(message):
    print(f"FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0**2 / mse)


def main(argv):
    if len(argv) != 6:
        print(__doc__, file=sys.stderr)
        return 2
    video_path, raw_path = argv[1], argv[2]
    width, height, fps = int(argv[3]), int(argv[4]), int(argv[5])

    raw = np.fromfile(raw_path, dtype=np.uint8)
    frame_len = width * height * 3
    if raw.size == 0 or raw.size % frame_len:
        fail(f"{raw_path}: {raw.size} bytes is not a whole number of {width}x{height}x3 frames")
    source = raw.reshape(-1, height, width, 3)
    n = source.shape[0]

    with av.open(video_path) as container:
        stream = container.streams.video[0]
        ctx = stream.codec_context
        if ctx.name != "h264" or ctx.pix_fmt != "yuv420p":
            fail(f"codec {ctx.name} / {ctx.pix_fmt}, expected h264 / yuv420p")
        if (ctx.width, ctx.height) != (width, height):
            fail(f"size {ctx.width}x{ctx.height}, expected {width}x{height}")
        if stream.average_rate != Fraction(fps):
            fail(f"average rate {stream.average_rate}, expected {fps}")
        if stream.frames != n:
            fail(f"container reports {stream.frames} frames, expected {n}")

        count = 0
        for i, frame in enumerate(container.decode(stream)):
            if i >= n:
                fail(f"more than {n} frames decoded")
            expected_t = i / fps
            if frame.time is None or abs(frame.time - expected_t) > TIME_TOLERANCE_S:
                fail(f"frame {i}: time {frame.time}, expected {expected_t:.6f}")
            rgb = frame.to_ndarray(format="rgb24")
            if rgb.shape != (height, width, 3):
                fail(f"frame {i}: shape {rgb.shape}")
            print(f"frame {i} time {frame.time:.6f} psnr {psnr(rgb, source[i]):.3f}")
            count += 1
    if count != n:
        fail(f"decoded {count} frames, expected {n}")
    print(f"ok frames {count}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
