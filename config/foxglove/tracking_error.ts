// backhoe_dob: the tracking error e = q_ref(t) - q(t) of each joint, from the reference
// (/reference_trajectory: the cycle, or teleop segments) and the state (/joint_states), the
// reference interpolated linearly at the state's stamp.  The same on a live gateway and on a
// bag (both carry these two topics under these names).  Source of the layout's user script
// (config/foxglove/backhoe_dob.json, "userNodes"); test/js checks it over a bag.

type Time = { sec: number; nsec: number };
type Output = {
  header: { stamp: Time; frame_id: string };
  name: string[];
  error: number[];
  reference: number[];
};
type Plan = { start: number; joints: string[]; times: number[]; positions: number[][] };

export const inputs = ["/reference_trajectory", "/joint_states"];
export const output = "/studio_script/tracking_error";

let plan: Plan | undefined;

// ROS 2 stamps decode as {sec, nanosec}; Foxglove's own Time is {sec, nsec}
function ns(t: any): number {
  return t.sec * 1e9 + (t.nanosec ?? t.nsec ?? 0);
}

function at(times: number[], t: number): [number, number] {
  if (t <= times[0]) return [0, 0];
  const last = times.length - 1;
  if (t >= times[last]) return [last, 0];
  let lo = 0;
  let hi = last;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    if (times[mid] <= t) lo = mid; else hi = mid;
  }
  return [lo, (t - times[lo]) / (times[lo + 1] - times[lo])];
}

export default function script(event: { topic: string; message: any }): Output | undefined {
  const m = event.message;
  if (event.topic === "/reference_trajectory") {
    if (m.points.length === 0) return undefined;
    plan = {
      start: ns(m.header.stamp),
      joints: Array.from(m.joint_names as string[]),
      times: m.points.map((p: any) => ns(p.time_from_start)),
      positions: m.points.map((p: any) => Array.from(p.positions as number[])),
    };
    return undefined;
  }
  if (plan === undefined) return undefined;
  const [i, f] = at(plan.times, ns(m.header.stamp) - plan.start);
  const next = plan.positions[Math.min(i + 1, plan.positions.length - 1)];
  const name: string[] = [];
  const error: number[] = [];
  const reference: number[] = [];
  plan.joints.forEach((joint, j) => {
    const k = (m.name as string[]).indexOf(joint);
    if (k < 0) return;
    const ref = plan!.positions[i][j] + f * (next[j] - plan!.positions[i][j]);
    name.push(joint);
    reference.push(ref);
    error.push(ref - m.position[k]);
  });
  const stamp = ns(m.header.stamp);
  return {
    header: { stamp: { sec: Math.floor(stamp / 1e9), nsec: Math.round(stamp % 1e9) },
              frame_id: "" },
    name,
    error,
    reference,
  };
}
