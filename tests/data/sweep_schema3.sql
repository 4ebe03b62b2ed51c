BEGIN TRANSACTION;
CREATE TABLE runs (
    settings_hash TEXT NOT NULL,
    sequence      TEXT NOT NULL,
    repetition    INTEGER NOT NULL,
    variant       TEXT NOT NULL,
    variant_json  TEXT NOT NULL,
    settings_json TEXT NOT NULL,
    seed          INTEGER NOT NULL,
    status        TEXT NOT NULL
                  CHECK (status IN ('running', 'ok', 'failed', 'interrupted')),
    error         TEXT,
    metrics_json  TEXT,
    started_at    REAL,
    finished_at   REAL,
    wall_s        REAL,
    out_dir       TEXT,
    owner_host    TEXT,
    owner_pid     INTEGER,
    owner_token   TEXT,
    heartbeat_at  REAL,
    attempts      INTEGER,
    PRIMARY KEY (settings_hash, sequence, repetition, variant)
);
INSERT INTO "runs" VALUES('57ca8b1b3bedc772','synthetic:a',0,'634388b93de4','{"extra_args": [], "max_frames": null, "version": "0.1.0"}','{"ORBextractor.iniThFAST": 12, "ORBextractor.nFeatures": 1000}',317337796,'ok',NULL,'{"sequence": "synthetic:a", "frames": 30, "max_frames": null, "ape_kf_rmse": 0.0011200000000000001, "ape_odom_rmse": 0.0026, "rpe_odom_rmse": 0.0012, "cpu_percent": 10.0, "mem_percent": 1.5, "fps": 29.0, "loops_closed": 1, "seed": 317337796}',1.79791109830313348763e+09,1.79791109906437063213e+09,7.43633973001124104484e-01,'/tmp/tmp7pqo859t/out/runs/57ca8b1b3bedc772/634388b93de4/seq-0d39ac8c_rep0','vm',31824,NULL,1.79791109830313348763e+09,1);
INSERT INTO "runs" VALUES('2b53cb69ae5e0772','synthetic:a',0,'634388b93de4','{"extra_args": [], "max_frames": null, "version": "0.1.0"}','{"ORBextractor.iniThFAST": 20, "ORBextractor.nFeatures": 1000}',790556271,'ok',NULL,'{"sequence": "synthetic:a", "frames": 30, "max_frames": null, "ape_kf_rmse": 0.0012000000000000001, "ape_odom_rmse": 0.0021, "rpe_odom_rmse": 0.002, "cpu_percent": 10.0, "mem_percent": 1.5, "fps": 29.0, "loops_closed": 1, "seed": 790556271}',1.79791109832021379468e+09,1.79791109876438093186e+09,4.32243113000367884524e-01,'/tmp/tmp7pqo859t/out/runs/2b53cb69ae5e0772/634388b93de4/seq-0d39ac8c_rep0','vm',31824,NULL,1.79791109832021379468e+09,1);
INSERT INTO "runs" VALUES('6962647174d197bf','synthetic:a',0,'634388b93de4','{"extra_args": [], "max_frames": null, "version": "0.1.0"}','{"ORBextractor.iniThFAST": 12, "ORBextractor.nFeatures": 2000}',211621868,'ok',NULL,'{"sequence": "synthetic:a", "frames": 30, "max_frames": null, "ape_kf_rmse": 0.00212, "ape_odom_rmse": 0.0043, "rpe_odom_rmse": 0.0012, "cpu_percent": 20.0, "mem_percent": 1.5, "fps": 28.0, "loops_closed": 1, "seed": 211621868}',1.79791109876541304593e+09,1.79791109945179486276e+09,6.75442212999769253656e-01,'/tmp/tmp7pqo859t/out/runs/6962647174d197bf/634388b93de4/seq-0d39ac8c_rep0','vm',31824,NULL,1.79791109876541304593e+09,1);
INSERT INTO "runs" VALUES('4c4d950b0aac220f','synthetic:a',0,'634388b93de4','{"extra_args": [], "max_frames": null, "version": "0.1.0"}','{"ORBextractor.iniThFAST": 20, "ORBextractor.nFeatures": 2000}',162710593,'ok',NULL,'{"sequence": "synthetic:a", "frames": 30, "max_frames": null, "ape_kf_rmse": 0.0022, "ape_odom_rmse": 0.0043, "rpe_odom_rmse": 0.002, "cpu_percent": 20.0, "mem_percent": 1.5, "fps": 28.0, "loops_closed": 1, "seed": 162710593}',1.79791109907213425634e+09,1.79791109964025282857e+09,0.524061748999884,'/tmp/tmp7pqo859t/out/runs/4c4d950b0aac220f/634388b93de4/seq-0d39ac8c_rep0','vm',31824,NULL,1.79791109907213425634e+09,1);
COMMIT;
PRAGMA user_version=3;
