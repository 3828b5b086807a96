"""The paired tests' oracle of server/src/stats (oracle_tests): scipy's
ttest_rel and wilcoxon, two-sided, on the pairs given as JSON on stdin
({"a": [...], "b": [...], "method": "exact" | "asymptotic"}). The Wilcoxon
variant is the one the Rust module pins: zeros dropped (zero_method
"wilcox"), no continuity correction, the method named. Prints JSON."""

import json
import sys

from scipy import stats

case = json.load(sys.stdin)
a, b = case["a"], case["b"]
t = stats.ttest_rel(a, b)
w = stats.wilcoxon(a, b, zero_method="wilcox", correction=False, method=case["method"])
json.dump({"t": float(t.statistic), "t_p": float(t.pvalue), "t_df": float(t.df),
           "w": float(w.statistic), "w_p": float(w.pvalue)}, sys.stdout)
