// The path check as the console words it: stretches merged into ranges, one short label per
// drawn segment placed without overlaps inside the image, a one-line summary with details.
// Pure functions but the summary's DOM.

import type { PathCheck } from "./api";
import { distanceToSegment, type Point } from "./path_editor";

/** Unreachable points apart by at most this many reachable ones, same reason: one range. */
export const MERGE_GAP_POINTS = 3;

export interface Range {
  first: number;
  last: number;
  reason: string;
}

/** The unreachable stretches as ranges: neighbours with the same reason merged. */
export function unreachableRanges(check: PathCheck): Range[] {
  const out: Range[] = [];
  for (const s of check.stretches) {
    if (s.reachable) continue;
    const prev = out[out.length - 1];
    if (prev && prev.reason === s.reason && s.first - prev.last <= MERGE_GAP_POINTS + 1) prev.last = s.last;
    else out.push({ first: s.first, last: s.last, reason: s.reason });
  }
  return out;
}

export function rangeText(r: Range): string {
  return r.first === r.last ? `point ${r.first}` : `points ${r.first}–${r.last}`;
}

export function percent(check: PathCheck): number {
  return Math.round(check.reachable_fraction * 100);
}

/** The confirm's question for a partly reachable path. */
export function partialQuestion(check: PathCheck): string {
  const ranges = unreachableRanges(check);
  const shown = ranges.slice(0, 3).map((r) => `${rangeText(r)} (${r.reason})`);
  const more = ranges.length > 3 ? ` and ${ranges.length - 3} more` : "";
  const list =
    ranges.length === 1
      ? `${rangeText(ranges[0]).replace(/^p/, "P")} ${ranges[0].first === ranges[0].last ? "is" : "are"} out of reach: ${ranges[0].reason}.`
      : `Out of reach: ${shown.join("; ")}${more}.`;
  return `Scan the reachable ${percent(check)} %? ${list}`;
}

/** Which drawn segment each checked point belongs to: the nearest, in the image of the check. */
export function segmentOfPoints(points_px: number[][], drawn: Point[]): number[] {
  if (drawn.length < 2) return points_px.map(() => 0);
  return points_px.map((p) => {
    let best = 0;
    let bestD = Infinity;
    for (let i = 0; i + 1 < drawn.length; i++) {
      const d = distanceToSegment([p[0], p[1]], drawn[i], drawn[i + 1]);
      if (d < bestD - 1e-9) {
        bestD = d;
        best = i;
      }
    }
    return best;
  });
}

export interface SegmentVerdict {
  segment: number;
  /** Indices of the checked points in this segment. */
  indices: number[];
  unreachable: number;
  /** The commonest reason among its unreachable points ('' when all reachable). */
  reason: string;
}

/** Per drawn segment: its points, how many are out of reach and why. */
export function segmentVerdicts(check: PathCheck, segmentOf: number[]): SegmentVerdict[] {
  const reasonAt: string[] = new Array(check.points_px.length).fill("");
  for (const s of check.stretches) {
    if (s.reachable) continue;
    for (let i = s.first; i <= s.last && i < reasonAt.length; i++) reasonAt[i] = s.reason || "out of reach";
  }
  const bySegment = new Map<number, SegmentVerdict>();
  segmentOf.forEach((seg, i) => {
    if (i >= reasonAt.length) return;
    let v = bySegment.get(seg);
    if (!v) bySegment.set(seg, (v = { segment: seg, indices: [], unreachable: 0, reason: "" }));
    v.indices.push(i);
  });
  for (const v of bySegment.values()) {
    const counts = new Map<string, number>();
    for (const i of v.indices) {
      if (!reasonAt[i]) continue;
      v.unreachable += 1;
      counts.set(reasonAt[i], (counts.get(reasonAt[i]) ?? 0) + 1);
    }
    let best = 0;
    for (const [reason, n] of counts) if (n > best) [best, v.reason] = [n, reason];
  }
  return [...bySegment.values()].sort((a, b) => a.segment - b.segment);
}

/** A segment's label: short. */
export function segmentLabel(v: SegmentVerdict): string {
  if (!v.unreachable) return `${v.segment + 1}: ok`;
  const pct = Math.round((100 * v.unreachable) / Math.max(1, v.indices.length));
  const reason = v.reason.length > 26 ? `${v.reason.slice(0, 25)}…` : v.reason;
  return `${v.segment + 1}: ${pct} % out · ${reason}`;
}

export interface Box {
  x: number;
  y: number;
  w: number;
  h: number;
}

export interface PlacedLabel extends Box {
  text: string;
  anchor: [number, number];
  /** False when no free place was found (then it overlaps or is clipped: never expected). */
  free: boolean;
}

export function overlaps(a: Box, b: Box, margin = 0): boolean {
  return a.x < b.x + b.w + margin && b.x < a.x + a.w + margin && a.y < b.y + b.h + margin && b.y < a.y + a.h + margin;
}

export function inside(a: Box, width: number, height: number): boolean {
  return a.x >= 0 && a.y >= 0 && a.x + a.w <= width && a.y + a.h <= height;
}

/**
 * Greedy placement: each label at the first candidate around its anchor (8 directions at
 * growing distances) inside the image and clear of the labels placed before it; failing all,
 * the free spot of a coarse grid nearest to the anchor.
 */
export function placeLabels(
  items: { text: string; anchor: [number, number]; w: number; h: number }[],
  width: number,
  height: number,
  gap: number,
): PlacedLabel[] {
  const placed: PlacedLabel[] = [];
  const free = (b: Box) => inside(b, width, height) && placed.every((p) => !overlaps(b, p, gap));
  for (const it of items) {
    const [ax, ay] = it.anchor;
    let found: Box | null = null;
    for (const r of [1, 2.5, 4.5, 7, 10]) {
      const d = r * gap * 2;
      for (const [dx, dy] of [[1, -1], [1, 1], [-1, -1], [-1, 1], [0, -1], [0, 1], [1, 0], [-1, 0]]) {
        const x = dx > 0 ? ax + d : dx < 0 ? ax - d - it.w : ax - it.w / 2;
        const y = dy > 0 ? ay + d : dy < 0 ? ay - d - it.h : ay - it.h / 2;
        const b = { x, y, w: it.w, h: it.h };
        if (free(b)) {
          found = b;
          break;
        }
      }
      if (found) break;
    }
    if (!found) {
      let bestD = Infinity;
      const step = Math.max(4, gap * 2);
      for (let y = 0; y + it.h <= height; y += step) {
        for (let x = 0; x + it.w <= width; x += step) {
          const b = { x, y, w: it.w, h: it.h };
          const d = Math.hypot(x + it.w / 2 - ax, y + it.h / 2 - ay);
          if (d < bestD && free(b)) {
            bestD = d;
            found = b;
          }
        }
      }
    }
    const ok = found !== null;
    const b = found ?? {
      x: Math.min(Math.max(0, ax), Math.max(0, width - it.w)),
      y: Math.min(Math.max(0, ay), Math.max(0, height - it.h)),
      w: it.w,
      h: it.h,
    };
    placed.push({ ...b, text: it.text, anchor: it.anchor, free: ok });
  }
  return placed;
}

/** The summary: one line, the whole list under a "details" disclosure. */
export function renderSummary(el: HTMLElement, state: string, line: string, details: string[] = []): void {
  el.dataset.state = state;
  el.replaceChildren();
  const span = document.createElement("span");
  span.className = "check-line";
  span.textContent = line;
  span.title = line;
  el.append(span);
  if (details.length) {
    const d = document.createElement("details");
    const s = document.createElement("summary");
    s.textContent = "details";
    const ul = document.createElement("ul");
    for (const text of details) {
      const li = document.createElement("li");
      li.textContent = text;
      ul.append(li);
    }
    d.append(s, ul);
    el.append(d);
  }
}

/** The check's summary line and its details. */
export function checkSummary(check: PathCheck, outside: number): { state: string; line: string; details: string[] } {
  const ranges = unreachableRanges(check);
  const pct = percent(check);
  const n = check.points_px.length;
  const rect = outside ? ` · ${outside} drawn point${outside > 1 ? "s" : ""} outside the visibility rectangle` : "";
  const details = ranges.map((r) => `${rangeText(r)}: ${r.reason}`);
  details.push(`${n} points, checked in ${check.wall_time_s.toFixed(2)} s`);
  if (!ranges.length) {
    return { state: "ok", line: `whole path reachable (${n} points, checked in ${check.wall_time_s.toFixed(2)} s)${rect}`, details: [] };
  }
  const first = `${rangeText(ranges[0])}: ${ranges[0].reason}`;
  const more = ranges.length > 1 ? ` (+${ranges.length - 1} more)` : "";
  const refusal = pct === 0 ? " · Start refused: nothing to scan" : "";
  return { state: "unreachable", line: `${pct}% reachable — ${first}${more}${refusal}${rect}`, details };
}
