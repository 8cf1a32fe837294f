"""The paper's numbers (FACTS.md §6), the tables they belong to and the noise labels of Table 3."""

#: The paper's numbers (FACTS.md §6): table -> method -> metric.
PAPER = {
    "table1": {
        f"ours v={v}": {"epe": e, "acc_0.05": a5, "acc_0.1": a1, "chamfer": cd}
        for v, e, a5, a1, cd in [
            (32, 0.3003, 0.2143, 0.6223, 0.1291),
            (64, 0.2720, 0.2548, 0.6641, 0.1158),
            (128, 0.2342, 0.3401, 0.7556, 0.0949),
            (256, 0.2907, 0.2125, 0.6279, 0.1264),
            (512, 0.2994, 0.1928, 0.6061, 0.1290),
        ]
    },
    "table2": {
        "F3D": {"epe": 0.3648, "acc_0.05": 0.1001, "acc_0.1": 0.4518},
        "ours": {"epe": 0.2342, "acc_0.05": 0.3401, "acc_0.1": 0.7556},
    },
    "table3": {
        "F3D + G.D.": {"epe": 0.4392, "acc_0.05": 0.0675, "acc_0.1": 0.3447},
        "ours + G.D.": {"epe": 0.3128, "acc_0.05": 0.2092, "acc_0.1": 0.6130},
        "F3D + D.I.": {"epe": 0.3749, "acc_0.05": 0.1167, "acc_0.1": 0.4607},
        "ours + D.I.": {"epe": 0.2689, "acc_0.05": 0.2404, "acc_0.1": 0.6584},
        "F3D + P.O.": {"epe": 0.5738, "acc_0.05": 0.0481, "acc_0.1": 0.2405},
        "ours + P.O.": {"epe": 0.4156, "acc_0.05": 0.1049, "acc_0.1": 0.4091},
    },
    "table4": {
        "ICP": {"epe": 0.5019, "acc_0.05": 0.0762, "acc_0.1": 0.0762},
        "FlowNet3D EM": {"epe": 0.5807, "acc_0.05": 0.0264, "acc_0.1": 0.1221},
        "FlowNet3D LM": {"epe": 0.7876, "acc_0.05": 0.0027, "acc_0.1": 0.0183},
        "F3D": {"epe": 0.1694, "acc_0.05": 0.2537, "acc_0.1": 0.5785},
        "ours": {"epe": 0.1453, "acc_0.05": 0.2927, "acc_0.1": 0.6221},
    },
    "table5": {
        "F3D": {"epe": 0.2113, "acc_0.05": 0.0879, "acc_0.1": 0.3285},
        "ours": {"epe": 0.1755, "acc_0.05": 0.1127, "acc_0.1": 0.4325},
    },
}

TABLES = ("table1", "table2", "table3", "table4", "table5")

#: Table 3's rows: noise kind -> label. 'di' is the paper's D.I. (one centre and its moved position);
#: 'di2' crops around two independent centres, another reading of the paper's sentence, kept beside it.
NOISE_LABEL = {"gd": "G.D.", "di": "D.I.", "di2": "D.I. (two centres)", "po": "P.O."}
