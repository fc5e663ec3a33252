// Creates the account the coworkcell services use, on the first start of the mongo
// container (the image runs /docker-entrypoint-initdb.d/*.js with mongosh, as the root
// user, only while the data volume is empty). The services get readWrite on their own
// database and nothing else; the root account stays for administration.
// Values come from compose.yaml: MONGO_APP_USERNAME_FILE, MONGO_APP_PASSWORD_FILE (files the
// credentials container wrote; MONGO_APP_USERNAME, MONGO_APP_PASSWORD themselves also work),
// HRC_MONGO_DB.
(function createAppUser(env, adminDb) {
  const fromFile = (name) => env[name + "_FILE"] ? require("fs").readFileSync(env[name + "_FILE"], "utf8").trim() : env[name];
  const user = fromFile("MONGO_APP_USERNAME");
  const pwd = fromFile("MONGO_APP_PASSWORD");
  const dbName = env.HRC_MONGO_DB || "coworkcell";
  if (!user || !pwd) {
    // Throwing aborts the first start, so the stack never runs with an account missing.
    throw new Error("MONGO_APP_USERNAME and MONGO_APP_PASSWORD must be set (see compose.yaml)");
  }
  if (!/^[A-Za-z0-9_-]{1,63}$/.test(dbName)) {
    throw new Error(`HRC_MONGO_DB=${JSON.stringify(dbName)} is not a valid database name`);
  }
  const roles = [{ role: "readWrite", db: dbName }];
  if (adminDb.getUser(user) === null) {
    adminDb.createUser({ user: user, pwd: pwd, roles: roles });
    print(`coworkcell: created user ${user} with readWrite on ${dbName}`);
  } else {
    adminDb.updateUser(user, { pwd: pwd, roles: roles });
    print(`coworkcell: updated user ${user} (readWrite on ${dbName})`);
  }
})(process.env, db.getSiblingDB("admin"));
