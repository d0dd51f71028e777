"""Numba kernels of S-RRT* (DESIGN.md §2.3): growth with choose-parent, rewire and tree merging.

The tree lives in flat arrays (`services.planner.srrt.Tree` owns them); these kernels mutate
them in place. Every function is plain Python too (``fn.py_func``): the tests run the same
growth interpreted and compiled and compare the trees, and compare the stored costs with an
independent recomputation from each node's path (`srrt.recompute_costs_reference`).

Cost bookkeeping (DESIGN.md §2.2), per node n with parent p:

    cm[n]      = cm[p] + factor[n] * |x_n - x_p|            factor = max(1 + Σ cumulative densities at n, min_edge_factor)
    cbest[n,k] = max(cbest[p,k], cval[n,k])                 best magnitude of consumable k along the path
    cost[n]    = cm[n] + Σ_k csign[k] * cbest[n,k]          csign = +1 repulsive, -1 attractive

A rewire or merge changes a node's path, so ``propagate`` recomputes its whole subtree.
Neighbour queries use one grid of spatial bins per tree (linked lists through ``node_next``), so
growth costs about linear time in the node count instead of quadratic. A new node's neighbours are
the ``max_neighbours`` nearest of its own tree (choose parent, rewire) and, kept apart, the nearest
of the other trees (merge): where a tree is dense its own nodes would crowd out the other tree.

Clearance: a node needs ``clearance >= r_safe``; an edge is checked by sphere tracing on the
clearance raster (clearance is 1-Lipschitz, so the stretch of ``c - limit`` ahead of a point with
clearance ``c`` is clear; steps never exceed half a pixel once within that of the limit).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def raster_at(raster, ox, oy, res, x, y):
    """Value of the pixel containing (x, y) (0 outside the map: outside is an obstacle)."""
    ix = int(math.floor((x - ox) / res))
    iy = int(math.floor((y - oy) / res))
    if iy < 0 or ix < 0 or iy >= raster.shape[0] or ix >= raster.shape[1]:
        return 0.0
    return raster[iy, ix]


@njit(cache=True)
def segment_free(clear, ox, oy, res, ax, ay, bx, by, limit):
    """True iff every point of a -> b keeps clearance >= limit (sphere tracing on the raster).

    Traced from the lower endpoint (by x, then y) whichever way it is asked: a trace can step over
    a sliver below the limit, and an edge must get the same answer both ways (reversed by a merge,
    checked again by `SRRTStar.path_clearance_ok`).
    """
    if bx < ax or (bx == ax and by < ay):
        ax, ay, bx, by = bx, by, ax, ay
    dx = bx - ax
    dy = by - ay
    length = math.sqrt(dx * dx + dy * dy)
    s = 0.0
    min_step = 0.5 * res
    while True:
        f = s / length if length > 0.0 else 0.0
        c = raster_at(clear, ox, oy, res, ax + f * dx, ay + f * dy)
        if c < limit:
            return False
        if s >= length:
            return True
        s = min(s + max(c - limit, min_step), length)


@njit(cache=True)
def stamp_obstacles(clear, iy, ix, radius_px, res):
    """Lower ``clear`` to the distance (metres, pixel centre to pixel centre) to each obstacle pixel, within radius_px."""
    h, w = clear.shape
    r = int(math.ceil(radius_px))
    for k in range(iy.shape[0]):
        cy, cx = iy[k], ix[k]
        for y in range(max(cy - r, 0), min(cy + r + 1, h)):
            for x in range(max(cx - r, 0), min(cx + r + 1, w)):
                d = res * math.sqrt((y - cy) ** 2 + (x - cx) ** 2)
                if d < clear[y, x]:
                    clear[y, x] = d


@njit(cache=True)
def add_child(first_child, next_sib, prev_sib, p, c):
    head = first_child[p]
    next_sib[c] = head
    prev_sib[c] = -1
    if head >= 0:
        prev_sib[head] = c
    first_child[p] = c


@njit(cache=True)
def remove_child(first_child, next_sib, prev_sib, p, c):
    if prev_sib[c] >= 0:
        next_sib[prev_sib[c]] = next_sib[c]
    else:
        first_child[p] = next_sib[c]
    if next_sib[c] >= 0:
        prev_sib[next_sib[c]] = prev_sib[c]
    next_sib[c] = -1
    prev_sib[c] = -1


@njit(cache=True)
def set_from_parent(xy, parent, factor, cval, csign, cm, cbest, cost, n):
    """Recompute node n's costs from its parent's (the bookkeeping in the module docstring)."""
    p = parent[n]
    dx = xy[n, 0] - xy[p, 0]
    dy = xy[n, 1] - xy[p, 1]
    cm[n] = cm[p] + factor[n] * math.sqrt(dx * dx + dy * dy)
    total = cm[n]
    for k in range(cval.shape[1]):
        best = max(cbest[p, k], cval[n, k])
        cbest[n, k] = best
        total += csign[k] * best
    cost[n] = total


@njit(cache=True)
def propagate(xy, parent, first_child, next_sib, factor, cval, csign, cm, cbest, cost, start, stack):
    """Recompute the costs of ``start`` and all its descendants (after its path changed)."""
    top = 0
    stack[top] = start
    top += 1
    while top > 0:
        top -= 1
        n = stack[top]
        set_from_parent(xy, parent, factor, cval, csign, cm, cbest, cost, n)
        c = first_child[n]
        while c >= 0:
            stack[top] = c
            top += 1
            c = next_sib[c]


@njit(cache=True)
def reroot(parent, first_child, next_sib, prev_sib, b, a):
    """Make b the root of its tree by reversing the path b -> root, then hang b under a."""
    prev = a
    node = b
    while node >= 0:
        up = parent[node]
        if up >= 0:
            remove_child(first_child, next_sib, prev_sib, up, node)
        parent[node] = prev
        add_child(first_child, next_sib, prev_sib, prev, node)
        prev = node
        node = up


@njit(cache=True)
def bin_of(x, y, bx0, by0, bin_size, nbx, nby):
    """(ix, iy) of the spatial bin holding (x, y), clamped to the grid of bins."""
    ix = min(max(int(math.floor((x - bx0) / bin_size)), 0), nbx - 1)
    iy = min(max(int(math.floor((y - by0) / bin_size)), 0), nby - 1)
    return ix, iy


@njit(cache=True)
def bin_insert(bin_head, node_next, lab, node, x, y, bx0, by0, bin_size):
    """Push a node on its tree's list of its spatial bin (one grid of bins per tree label)."""
    ix, iy = bin_of(x, y, bx0, by0, bin_size, bin_head.shape[2], bin_head.shape[1])
    node_next[node] = bin_head[lab, iy, ix]
    bin_head[lab, iy, ix] = node


@njit(cache=True)
def bin_splice(bin_head, node_next, absorbed, survivor):
    """Move every node of tree ``absorbed`` onto the bin lists of tree ``survivor``."""
    for iy in range(bin_head.shape[1]):
        for ix in range(bin_head.shape[2]):
            head = bin_head[absorbed, iy, ix]
            if head < 0:
                continue
            tail = head
            while node_next[tail] >= 0:
                tail = node_next[tail]
            node_next[tail] = bin_head[survivor, iy, ix]
            bin_head[survivor, iy, ix] = head
            bin_head[absorbed, iy, ix] = -1


@njit(cache=True)
def bin_boxes(bin_head):
    """[labels, 4]: (ix_lo, iy_lo, ix_hi, iy_hi) of the bins holding nodes of each tree (lo > hi: none)."""
    n_labels, nby, nbx = bin_head.shape
    box = np.empty((n_labels, 4), dtype=np.int64)
    for t in range(n_labels):
        box[t, 0], box[t, 1], box[t, 2], box[t, 3] = nbx, nby, -1, -1
        for iy in range(nby):
            for ix in range(nbx):
                if bin_head[t, iy, ix] >= 0:
                    extend_box(box, t, ix, iy)
    return box


@njit(cache=True)
def extend_box(box, t, ix, iy):
    """Tree t now has a node in bin (ix, iy)."""
    box[t, 0] = min(box[t, 0], ix)
    box[t, 1] = min(box[t, 1], iy)
    box[t, 2] = max(box[t, 2], ix)
    box[t, 3] = max(box[t, 3], iy)


@njit(cache=True)
def nearest_in_tree(bin_head, node_next, xy, lab, qx, qy, bx0, by0, bin_size, box):
    """Nearest node of tree ``lab`` to (qx, qy) by rings of bins: (index or -1, squared distance).

    Only the bins inside the tree's box (`bin_boxes`) are visited, in the order of the whole
    rings (rows up, then columns right): the bins left out are empty, so the same nodes are met in
    the same order and the answer is the same, ties included. Campus samples fall far from a young
    tree, and the empty rings in between were most of the cost.
    """
    nby = bin_head.shape[1]
    nbx = bin_head.shape[2]
    x_lo, y_lo, x_hi, y_hi = box[lab, 0], box[lab, 1], box[lab, 2], box[lab, 3]
    best = -1
    best_d2 = math.inf
    if x_lo > x_hi:
        return best, best_d2
    cx, cy = bin_of(qx, qy, bx0, by0, bin_size, nbx, nby)
    first = max(x_lo - cx, cx - x_hi, y_lo - cy, cy - y_hi, 0)  # the rings before it miss the box
    for ring in range(first, max(nbx, nby) + 1):
        for iy in range(max(cy - ring, y_lo), min(cy + ring, y_hi) + 1):
            edge = iy == cy - ring or iy == cy + ring
            step = 1 if edge else 2 * ring
            ix = cx - ring
            if edge:
                ix = max(ix, x_lo)
            while ix <= min(cx + ring, x_hi):
                if ix >= x_lo:
                    node = bin_head[lab, iy, ix]
                    while node >= 0:
                        dx = xy[node, 0] - qx
                        dy = xy[node, 1] - qy
                        d2 = dx * dx + dy * dy
                        if d2 < best_d2:
                            best_d2 = d2
                            best = node
                        node = node_next[node]
                if step == 0:
                    break
                ix += step
        # Every node in a further ring is at least ring * bin_size away.
        if best >= 0 and best_d2 <= (ring * bin_size) ** 2:
            break
    return best, best_d2


@njit(cache=True)
def keep_nearest(idx, dist, m, k, node, d):
    """Offer ``node`` at distance ``d`` to the k nearest, kept as a max-heap in idx/dist[:m]; returns m."""
    if m < k:
        j = m
        m += 1
    elif d < dist[0]:
        j = 0
        # Drop the furthest (the root) and sift the newcomer down from there.
        while True:
            left = 2 * j + 1
            if left >= m:
                break
            child = left + 1 if left + 1 < m and dist[left + 1] > dist[left] else left
            if dist[child] <= d:
                break
            idx[j], dist[j] = idx[child], dist[child]
            j = child
        idx[j], dist[j] = node, d
        return m
    else:
        return m
    while j > 0:
        up = (j - 1) // 2
        if dist[up] >= d:
            break
        idx[j], dist[j] = idx[up], dist[up]
        j = up
    idx[j], dist[j] = node, d
    return m


@njit(cache=True)
def order_by(values, order, m):
    """order[:m] = the indices 0..m-1 sorted by values (insertion sort: m is at most max_neighbours)."""
    for j in range(m):
        v = values[j]
        k = j
        while k > 0 and values[order[k - 1]] > v:
            order[k] = order[k - 1]
            k -= 1
        order[k] = j


@njit(cache=True)
def grow(xy, parent, label, limit, factor, cval, csign, cm, cbest, cost, first_child, next_sib, prev_sib,
         label_alive, samples, n, n_max, clear, density, cons, ox, oy, res, r_safe, step, r_max, gamma,
         max_neighbours, min_factor, scratch_idx, scratch_d, scratch_c, scratch_ok, scratch_order, other_idx,
         other_d, stack, mark, bin_head, node_next, bx0, by0, bin_size):
    """Grow the trees with ``samples`` [S, 2] until n_max nodes; returns (n, samples used, merges).

    For each sample and each live tree (label): steer from the tree's nearest node, choose the
    cheapest collision-free parent among the neighbours, insert, rewire the neighbours through the
    new node, and merge any other tree that the new node reaches (the smaller label survives, so
    the robot's tree, label 0, absorbs the others).
    """
    n_labels = label_alive.shape[0]
    best_i = np.empty(n_labels, dtype=np.int64)
    best_d = np.empty(n_labels)
    used = 0
    merges = 0
    n_cons = cval.shape[1]
    box = bin_boxes(bin_head)
    for s in range(samples.shape[0]):
        if n >= n_max:
            break
        used += 1
        qx = samples[s, 0]
        qy = samples[s, 1]
        for t in range(n_labels):
            best_i[t] = -1
            best_d[t] = math.inf
            if label_alive[t]:
                best_i[t], best_d[t] = nearest_in_tree(bin_head, node_next, xy, t, qx, qy, bx0, by0, bin_size, box)
        for t in range(n_labels):
            if n >= n_max:
                break
            if not label_alive[t] or best_i[t] < 0:
                continue
            near = best_i[t]
            dist = math.sqrt(best_d[t])
            if dist < 1e-9:
                continue
            f = min(1.0, step / dist)
            nx = xy[near, 0] + f * (qx - xy[near, 0])
            ny = xy[near, 1] + f * (qy - xy[near, 1])
            if raster_at(clear, ox, oy, res, nx, ny) < r_safe:
                continue
            if not segment_free(clear, ox, oy, res, xy[near, 0], xy[near, 1], nx, ny, min(limit[near], r_safe)):
                continue
            # Neighbours: the shrinking RRT* radius, at least the steer step, at most r_max.
            radius = min(r_max, max(step, gamma * math.sqrt(math.log(n + 1.0) / (n + 1.0))))
            r2 = radius * radius
            m = 0
            nby = bin_head.shape[1]
            nbx = bin_head.shape[2]
            lo_x, lo_y = bin_of(nx - radius, ny - radius, bx0, by0, bin_size, nbx, nby)
            hi_x, hi_y = bin_of(nx + radius, ny + radius, bx0, by0, bin_size, nbx, nby)
            # The nearest of this tree (choose parent, rewire) and, apart, of the others (merge):
            # in a dense tree the nearest would all be its own, and the other tree never met.
            m_other = 0
            for u in range(n_labels):
                if not label_alive[u]:
                    continue
                for iy in range(max(lo_y, box[u, 1]), min(hi_y, box[u, 3]) + 1):  # the rest of the bins are empty
                    for ix in range(max(lo_x, box[u, 0]), min(hi_x, box[u, 2]) + 1):
                        i = bin_head[u, iy, ix]
                        while i >= 0:
                            dx = xy[i, 0] - nx
                            dy = xy[i, 1] - ny
                            d2 = dx * dx + dy * dy
                            if d2 <= r2:
                                if u == t:
                                    m = keep_nearest(scratch_idx, scratch_d, m, max_neighbours, i, d2)
                                else:
                                    m_other = keep_nearest(other_idx, other_d, m_other, max_neighbours, i, d2)
                            i = node_next[i]
            for j in range(m):
                scratch_d[j] = math.sqrt(scratch_d[j])
            for j in range(m_other):
                other_d[j] = math.sqrt(other_d[j])
            # The values of the sources at the new node.
            new = n
            fac = max(1.0 + raster_at(density, ox, oy, res, nx, ny), min_factor)
            for k in range(n_cons):
                cval[new, k] = raster_at(cons[k], ox, oy, res, nx, ny)
            # Choose parent: candidates of this tree by cost, the first with a free edge wins.
            for j in range(m):
                i = scratch_idx[j]
                scratch_ok[j] = -1
                c = cm[i] + fac * scratch_d[j]
                for k in range(n_cons):
                    c += csign[k] * max(cbest[i, k], cval[new, k])
                scratch_c[j] = c
            order_by(scratch_c, scratch_order, m)
            chosen = -1
            for jj in range(m):
                j = scratch_order[jj]
                i = scratch_idx[j]
                ok = i == near or segment_free(clear, ox, oy, res, xy[i, 0], xy[i, 1], nx, ny, min(limit[i], r_safe))
                scratch_ok[j] = 1 if ok else 0
                if ok:
                    chosen = i
                    break
            if chosen < 0:
                continue
            xy[new, 0] = nx
            xy[new, 1] = ny
            parent[new] = chosen
            label[new] = t
            limit[new] = r_safe
            factor[new] = fac
            first_child[new] = -1
            add_child(first_child, next_sib, prev_sib, chosen, new)
            set_from_parent(xy, parent, factor, cval, csign, cm, cbest, cost, new)
            bin_insert(bin_head, node_next, t, new, nx, ny, bx0, by0, bin_size)
            new_bx, new_by = bin_of(nx, ny, bx0, by0, bin_size, nbx, nby)
            extend_box(box, t, new_bx, new_by)
            n += 1
            # Rewire: a neighbour of this tree gets the new node as parent if that is cheaper.
            # Ancestors of the new node are skipped (consumables make costs non-monotone along a
            # path, so "cheaper" alone would not rule out a cycle).
            a = new
            while a >= 0:
                mark[a] = new
                a = parent[a]
            for j in range(m):
                i = scratch_idx[j]
                if mark[i] == new:
                    continue
                c = cm[new] + factor[i] * scratch_d[j]
                for k in range(n_cons):
                    c += csign[k] * max(cbest[new, k], cval[i, k])
                if c >= cost[i] - 1e-9:
                    continue
                ok = scratch_ok[j] == 1 or (scratch_ok[j] == -1 and segment_free(
                    clear, ox, oy, res, nx, ny, xy[i, 0], xy[i, 1], min(limit[i], r_safe)))
                if not ok:
                    continue
                remove_child(first_child, next_sib, prev_sib, parent[i], i)
                parent[i] = new
                add_child(first_child, next_sib, prev_sib, new, i)
                propagate(xy, parent, first_child, next_sib, factor, cval, csign, cm, cbest, cost, i, stack)
            # Merge: another tree within reach of the new node joins this one (or this one joins it).
            for u in range(n_labels):
                if u == t or not label_alive[u]:
                    continue
                link = -1
                link_d = math.inf
                for j in range(m_other):
                    i = other_idx[j]
                    if label[i] == u and other_d[j] < link_d:
                        if segment_free(clear, ox, oy, res, nx, ny, xy[i, 0], xy[i, 1], min(limit[i], r_safe)):
                            link = i
                            link_d = other_d[j]
                if link < 0:
                    continue
                survivor = min(t, u)
                absorbed = max(t, u)
                if survivor == t:
                    reroot(parent, first_child, next_sib, prev_sib, link, new)
                    start = link
                else:
                    reroot(parent, first_child, next_sib, prev_sib, new, link)
                    start = new
                for i in range(n):
                    if label[i] == absorbed:
                        label[i] = survivor
                bin_splice(bin_head, node_next, absorbed, survivor)
                extend_box(box, survivor, box[absorbed, 0], box[absorbed, 1])
                extend_box(box, survivor, box[absorbed, 2], box[absorbed, 3])
                label_alive[absorbed] = False
                propagate(xy, parent, first_child, next_sib, factor, cval, csign, cm, cbest, cost, start, stack)
                merges += 1
                t = survivor
    return n, used, merges


@njit(cache=True)
def path_costs(xy, parent, first_child, next_sib, roots, factor, cval, csign, n, stack):
    """Costs of every node from scratch in tree order (for the selection's sources): (cm, cost)."""
    cm = np.zeros(n)
    cost = np.zeros(n)
    cbest = np.zeros((n, cval.shape[1]))
    for r in roots:
        if parent[r] >= 0:
            continue  # an absorbed root: reached from its new tree
        cm[r] = 0.0
        total = 0.0
        for k in range(cval.shape[1]):
            cbest[r, k] = cval[r, k]
            total += csign[k] * cval[r, k]
        cost[r] = total
        c = first_child[r]
        while c >= 0:
            propagate(xy, parent, first_child, next_sib, factor, cval, csign, cm, cbest, cost, c, stack)
            c = next_sib[c]
    return cm, cost


@njit(cache=True)
def kept_parents(parent, keep, index, kept, out):
    """out[j] = index of kept[j]'s nearest kept ancestor (-1: none), for `Tree.decimated` (a plan's every view)."""
    for j in range(kept.shape[0]):
        p = parent[kept[j]]
        while p >= 0 and not keep[p]:
            p = parent[p]
        out[j] = index[p] if p >= 0 else -1


@njit(cache=True)
def scan_points(ranges32, range_min, range_max, mount_x, mount_y, cos, sin):
    """(x, y) in the robot frame of a scan's valid returns (REP-117, as `LaserScan.valid_returns`), in beam order."""
    n = ranges32.shape[0]
    x = np.empty(n)
    y = np.empty(n)
    m = 0
    for i in range(n):
        r = np.float64(ranges32[i])
        if math.isfinite(r) and r >= range_min and r <= range_max and r > 0:
            x[m] = mount_x + r * cos[i]
            y[m] = mount_y + r * sin[i]
            m += 1
    return x[:m], y[:m]


@njit(cache=True)
def nearest_ahead(x, y, half_width):
    """The smallest x > 0 among the points with |y| <= half_width (inf if none)."""
    best = math.inf
    for k in range(x.shape[0]):
        if x[k] > 0.0 and abs(y[k]) <= half_width and x[k] < best:
            best = x[k]
    return best
