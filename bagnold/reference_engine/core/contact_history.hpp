// Contact history: the tangential displacement u_t of Eq 4 (tangential.hpp) of every
// touching pair, stored beside its neighbour-list entry and carried from one list to the
// next.
//
// u_t is odd in the pair, u_t(2, 1) = -u_t(1, 2). It is stored under the lower row index,
// as the half list stores its pair. An entry with u_t = 0 is the same as no contact (u_t
// starts at zero), so only non-zero entries are carried.
//
// Carry-over, one function for every case where the list changes under the history:
//   - a rebuild: the old list's non-zero entries become records (i, j, u_t), in list order;
//   - a spatial re-sort: the records' row indices are renumbered (renumber);
//   - a periodic wrap: positions change image, pairs do not, so nothing is needed;
//   - a checkpoint: the records are read back as written (history of set_history).
// carry_over then stores each record (i, j, u) under its lower index (swapping to (j, i, -u)
// where needed), sorts them by (i, j) and copies them into the matching entries of the new
// list in one merge pass. A record without an entry is a pair the new list does not hold;
// after a rebuild none is (a pair that touched at the last force evaluation is within
// (d_i + d_j)/2 + skin), and for a checkpoint set_history reports it.
#pragma once

#include <algorithm>
#include <cstdint>
#include <utility>
#include <vector>

#include "neighbor_list.hpp"
#include "vec.hpp"

namespace bagnold {

template <int D>
class ContactHistory {
public:
    struct Record {
        std::int64_t i, j;
        Vec<D> u;  // u_t of particle i relative to j
    };

    std::vector<Vec<D>> displacement;  // u_t per list entry; zero: no contact

    void clear() { displacement.clear(); }

    long active() const {
        long n = 0;
        for (const auto& u : displacement) n += u.is_zero() ? 0 : 1;
        return n;
    }

    // The contacts, as records sorted by (i, j).
    std::vector<Record> records(const NeighborList<D>& list) const {
        std::vector<Record> out;
        if (displacement.empty()) return out;
        const long n = static_cast<long>(list.offsets.size()) - 1;
        for (long i = 0; i < n; ++i)
            for (long k = list.offsets[i]; k < list.offsets[i + 1]; ++k)
                if (!displacement[k].is_zero())
                    out.push_back({i, list.partner[k], displacement[k]});
        return out;
    }

    // Rows were re-sorted: old row r is now row new_index[r].
    static void renumber(std::vector<Record>& records, const std::vector<long>& new_index) {
        for (auto& rec : records) {
            rec.i = new_index[rec.i];
            rec.j = new_index[rec.j];
        }
    }

    // Replaces the history by `records` on `list`; returns how many found their entry.
    long carry_over(std::vector<Record> records, const NeighborList<D>& list) {
        for (auto& rec : records) {
            if (rec.i > rec.j) {  // stored under the lower index; u_t is odd in (1, 2)
                std::swap(rec.i, rec.j);
                rec.u = -rec.u;
            }
        }
        auto by_pair = [](const Record& a, const Record& b) {
            return a.i != b.i ? a.i < b.i : a.j < b.j;
        };
        if (!std::is_sorted(records.begin(), records.end(), by_pair))
            std::sort(records.begin(), records.end(), by_pair);
        displacement.assign(list.partner.size(), Vec<D>{});
        // Merge: records and list entries are both in (i, j) order.
        long matched = 0;
        size_t r = 0;
        const long n = static_cast<long>(list.offsets.size()) - 1;
        for (long i = 0; i < n && r < records.size(); ++i) {
            while (r < records.size() && records[r].i < i) ++r;
            for (long k = list.offsets[i]; k < list.offsets[i + 1] && r < records.size(); ++k) {
                if (records[r].i != i) break;
                while (r < records.size() && records[r].i == i && records[r].j < list.partner[k])
                    ++r;
                if (r < records.size() && records[r].i == i && records[r].j == list.partner[k]) {
                    displacement[k] = records[r].u;
                    ++matched;
                    ++r;
                }
            }
        }
        return matched;
    }

    // The contacts as (i, j, u) rows of 3 (y = 0 in 2D), in list order.
    void export_to(const NeighborList<D>& list, std::int64_t* i_out, std::int64_t* j_out,
                   double* u_out) const {
        long n = 0;
        const long rows = static_cast<long>(list.offsets.size()) - 1;
        for (long i = 0; i < rows; ++i)
            for (long k = list.offsets[i]; k < list.offsets[i + 1]; ++k) {
                if (displacement[k].is_zero()) continue;
                i_out[n] = i;
                j_out[n] = list.partner[k];
                u_out[3 * n] = u_out[3 * n + 1] = u_out[3 * n + 2] = 0.0;
                displacement[k].store(u_out, n);
                ++n;
            }
    }
};

}  // namespace bagnold
