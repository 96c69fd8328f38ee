// The camera: device list, the live stream, and JPEG frames sized for the models.

/** The long side of a sent frame: the models see 256×256 crops, so more only costs bytes. */
export const LONG_SIDE = 640;

/** The video inputs (labels appear once the page has camera permission). */
export async function cameras() {
  const devices = await navigator.mediaDevices.enumerateDevices();
  return devices.filter((d) => d.kind === 'videoinput');
}

/** Starts `deviceId` (or the default camera) in `video`; resolves once frames play. */
export async function start(video, deviceId) {
  if (video.srcObject) stop(video);
  const stream = await navigator.mediaDevices.getUserMedia({
    video: deviceId ? { deviceId: { exact: deviceId } } : true, audio: false,
  });
  video.srcObject = stream;
  await video.play();
  if (!video.videoWidth) await new Promise((r) => video.addEventListener('loadedmetadata', r, { once: true }));
  return stream;
}

export function stop(video) {
  const s = video.srcObject;
  if (s) s.getTracks().forEach((t) => t.stop());
  video.srcObject = null;
}

/** Grabs the current video frame into a canvas of long side `LONG_SIDE` and encodes it. */
export class Grabber {
  constructor() {
    this.canvas = document.createElement('canvas');
    this.ctx = this.canvas.getContext('2d');
  }

  /** `{jpeg: Blob, width, height}` of the frame now in `video`, or null before it plays. */
  async grab(video, quality = 0.8) {
    const w = video.videoWidth, h = video.videoHeight;
    if (!w || !h) return null;
    const s = Math.min(1, LONG_SIDE / Math.max(w, h));
    this.canvas.width = Math.round(w * s);
    this.canvas.height = Math.round(h * s);
    this.ctx.drawImage(video, 0, 0, this.canvas.width, this.canvas.height);
    const jpeg = await new Promise((r) => this.canvas.toBlob(r, 'image/jpeg', quality));
    return jpeg && { jpeg, width: this.canvas.width, height: this.canvas.height };
  }
}
